# Two replicas of the service on PostgreSQL behind one address (HAProxy, both ports), with an
# OpenTelemetry collector. From the repository root, make a key first (the server listens
# beyond loopback only with keys), then start:
#   mrta keys new --tenant demo --file deploy/keys.toml     # prints the key once
#   docker compose -f deploy/docker-compose.yml up --build
#   curl -H "Authorization: Bearer $KEY" localhost:8080/v1/policies
#   grpcurl -plaintext -H "authorization: Bearer $KEY" localhost:50051 list
# Any replica serves any session (they share the database), so the balancer spreads
# connections freely. The maps and models are the image's own; volumes hold data only.
x-mrta: &mrta
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: mrta:latest
  environment:
    MRTA_STORE: postgres://mrta:mrta@postgres:5432/mrta
    MRTA_KEYS: /run/secrets/keys
    MRTA_MAX_SESSIONS: "1000"
    MRTA_CONCURRENCY: "64"
    RUST_LOG: info
    OTEL_EXPORTER_OTLP_ENDPOINT: http://otel-collector:4317
    OTEL_SERVICE_NAME: mrta
  # the keys file, re-read when it changes: `mrta keys new` on the host reaches the replicas
  secrets: [keys]
  healthcheck:
    test: ["CMD", "/usr/local/bin/mrta", "health"]
    interval: 5s
    timeout: 3s
    retries: 3
    start_period: 30s
  depends_on:
    postgres: {condition: service_healthy}
    otel-collector: {condition: service_started}
  # longer than the server's drain (shutdown_grace_s, 30 s)
  stop_grace_period: 40s
services:
  mrta-1: *mrta
  mrta-2: *mrta
  lb:
    image: haproxy:3.0
    volumes:
      - ./haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    ports:
      - "8080:8080"
      - "50051:50051"
    depends_on:
      mrta-1: {condition: service_healthy}
      mrta-2: {condition: service_healthy}
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: mrta
      POSTGRES_PASSWORD: mrta
      POSTGRES_DB: mrta
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "mrta"]
      interval: 2s
      retries: 30
  otel-collector:
    image: otel/opentelemetry-collector-contrib:0.115.0
    command: ["--config=/etc/otelcol/config.yaml"]
    volumes:
      - ./otel-collector.yaml:/etc/otelcol/config.yaml:ro
    ports:
      - "4317:4317"
secrets:
  keys:
    file: ./keys.toml
volumes:
  pgdata: {}
