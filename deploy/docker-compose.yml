# The service and an OpenTelemetry collector beside it. From the repository root:
#   docker compose -f deploy/docker-compose.yml up --build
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
      RUST_LOG: info
      OTEL_EXPORTER_OTLP_ENDPOINT: http://otel-collector:4317
      OTEL_SERVICE_NAME: mrta
    volumes:
      - models:/srv/mrta/models:ro
    depends_on:
      - otel-collector
    stop_grace_period: 30s
  otel-collector:
    image: otel/opentelemetry-collector-contrib:0.115.0
    command: ["--config=/etc/otelcol/config.yaml"]
    volumes:
      - ./otel-collector.yaml:/etc/otelcol/config.yaml:ro
    ports:
      - "4317:4317"
volumes:
  models: {}
