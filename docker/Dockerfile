# alpaca server image. Build from the repository root:
#   docker build -f docker/Dockerfile -t alpaca .
# or `docker compose -f docker/compose.yaml up --build`.
#
# Stage 1 builds in release with libtorch from the PyPI wheel (scripts/setup-libtorch.sh);
# the binary carries an rpath to that libtorch, so stage 2 keeps it at the same path.

FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-venv python3-pip g++ \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
# libtorch first: the slowest layer, cached while only sources change.
COPY scripts/setup-libtorch.sh scripts/setup-libtorch.sh
RUN scripts/setup-libtorch.sh
COPY . .
RUN cargo build --release --locked --bins && mkdir -p models

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates curl libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --home /var/lib/alpaca --create-home alpaca
WORKDIR /app
# Same path as at build time (the binary's rpath points into it).
COPY --from=build /app/.venv /app/.venv
# The light front `alpaca` and `alpaca-full` (libtorch), side by side: the front
# hands the libtorch commands to the binary next to it.
COPY --from=build /app/target/release/alpaca /app/target/release/alpaca-full /usr/local/bin/
COPY --from=build /app/config /app/config
COPY --from=build /app/models /app/models
ENV ALPACA_ENV=production
USER alpaca
VOLUME ["/var/lib/alpaca"]
EXPOSE 8443
# Tokens: ALPACA__AUTH__TOKENS=... (production has no generated dev token).
# TLS: a self-signed certificate is generated under /var/lib/alpaca/tls unless
# ALPACA__SERVER__CERT_FILE / ALPACA__SERVER__KEY_FILE name mounted PEM files.
HEALTHCHECK --interval=30s --timeout=5s CMD curl -kfsS https://127.0.0.1:8443/healthz || exit 1
ENTRYPOINT ["alpaca"]
CMD ["serve"]
