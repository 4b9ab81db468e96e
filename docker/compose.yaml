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

  # --- Scale-out (issue 23; README "Cluster runbook"): `docker compose -f
  # docker/compose.yaml --profile cluster up --build` starts Postgres, two API nodes
  # (8444, 8445) and two workers; `--scale worker=N` adds workers. The services above
  # and `make run` (embedded SQLite) are unchanged.
  postgres:
    profiles: ["cluster"]
    image: postgres:15
    environment:
      POSTGRES_USER: alpaca
      POSTGRES_PASSWORD: ${ALPACA_PG_PASSWORD:-alpaca}
      POSTGRES_DB: alpaca
    volumes:
      - alpaca-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U alpaca -d alpaca"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped
  api1: &api
    profiles: ["cluster"]
    image: alpaca:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["serve", "--role", "api"]
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "8444:8443"
    environment: &cluster-env
      ALPACA__AUTH__TOKENS: ${ALPACA_TOKEN:?set ALPACA_TOKEN to the bearer token clients will use}
      ALPACA__SERVER__HOST: 0.0.0.0
      ALPACA__DATABASE__URL: postgres://alpaca:${ALPACA_PG_PASSWORD:-alpaca}@postgres:5432/alpaca
      # Trained models: one shared volume on every node (seeded from the image on first use).
      ALPACA__MODELS__DIR: /app/models
    volumes:
      - alpaca-models:/app/models
    stop_signal: SIGTERM
    stop_grace_period: 20s
    restart: unless-stopped
  api2:
    <<: *api
    ports:
      - "8445:8443"
  worker:
    profiles: ["cluster"]
    image: alpaca:latest
    command: ["worker"]
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      <<: *cluster-env
      RAYON_NUM_THREADS: "1"
    volumes:
      - alpaca-models:/app/models
    healthcheck:
      disable: true
    deploy:
      replicas: 2
    # SIGTERM: the running chunk finishes, then the worker exits; a killed worker's
    # chunk is claimed again once its lease (cluster.lease_secs) runs out.
    stop_signal: SIGTERM
    stop_grace_period: 60s
    restart: unless-stopped
volumes:
  alpaca-data:
  alpaca-pg:
  alpaca-models:
