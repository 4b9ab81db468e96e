# docker compose -f docker/compose.yaml up --build
# Needs ALPACA_TOKEN in the environment (the bearer token clients use).
services:
  alpaca:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: alpaca:latest
    ports:
      - "8443:8443"
    environment:
      ALPACA__AUTH__TOKENS: ${ALPACA_TOKEN:?set ALPACA_TOKEN to the bearer token clients will use}
      ALPACA__SERVER__HOST: 0.0.0.0
      # Optional: your own certificate (mount it read-only below).
      # ALPACA__SERVER__CERT_FILE: /etc/alpaca/tls/cert.pem
      # ALPACA__SERVER__KEY_FILE: /etc/alpaca/tls/key.pem
    volumes:
      - alpaca-data:/var/lib/alpaca
      # - ./tls:/etc/alpaca/tls:ro
    stop_signal: SIGTERM
    stop_grace_period: 20s
    restart: unless-stopped
volumes:
  alpaca-data:
