# The service on PostgreSQL, with an OpenTelemetry collector beside it. From the repository
# root, make a key first (the server listens beyond loopback only with keys), then start:
#   mrta keys new --tenant demo --file deploy/keys.toml     # prints the key once
#   docker compose -f deploy/docker-compose.yml up --build
#   curl -H "Authorization: Bearer $KEY" localhost:8080/v1/policies
# More replicas on the same database (any of them serves any session; put a load balancer in
# front instead of the fixed port):
#   docker compose -f deploy/docker-compose.yml up --build --scale mrta=3
services:
  mrta:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    ports:
      - "8080:8080"
    environment:
      MRTA_HTTP: 0.0.0.0:8080
      MRTA_MAX_SESSIONS: "1000"
      MRTA_CONCURRENCY: "64"
      MRTA_STORE: postgres://mrta:mrta@postgres:5432/mrta
      # re-read when it changes: `mrta keys new` on the host reaches the running service
      MRTA_KEYS_FILE: /etc/mrta/keys.toml
      RUST_LOG: info
      OTEL_EXPORTER_OTLP_ENDPOINT: http://otel-collector:4317
      OTEL_SERVICE_NAME: mrta
    volumes:
      - models:/srv/mrta/models:ro
      - ./keys.toml:/etc/mrta/keys.toml:ro
    depends_on:
      postgres: {condition: service_healthy}
      otel-collector: {condition: service_started}
    stop_grace_period: 30s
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
volumes:
  models: {}
  pgdata: {}
