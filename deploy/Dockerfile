# mrta service, CPU image. Build from the repository root:
#   docker build -f deploy/Dockerfile -t mrta .
# Stage 1 builds the binary; stage 2 takes the ONNX Runtime library from the PyPI wheel (the
# only place this project takes it from); stage 3 is the slim runtime.
FROM rust:1-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
# the workspace: the binary (src/), its crates, the two contracts, the page it embeds and the
# bundled maps `mrta loadtest --map ID` embeds
COPY src src
COPY crates crates
COPY proto proto
COPY ui ui
COPY maps maps
COPY benches benches
# the commit /metrics names (mrta_build_info): docker build --build-arg MRTA_COMMIT=$(git rev-parse --short HEAD)
ARG MRTA_COMMIT=unknown
RUN MRTA_COMMIT=$MRTA_COMMIT cargo build --release --locked --bin mrta

FROM python:3.11-slim-bookworm AS ort
RUN pip download --no-deps --only-binary=:all: onnxruntime==1.31.1 -d /wheels \
 && python -c "import zipfile,glob; z=zipfile.ZipFile(glob.glob('/wheels/*.whl')[0]); [z.extract(n,'/ort') for n in z.namelist() if n.startswith('onnxruntime/capi/libonnxruntime.so')]"

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates libgomp1 \
 && rm -rf /var/lib/apt/lists/* && useradd --system --uid 10001 mrta
COPY --from=build /src/target/release/mrta /usr/local/bin/mrta
COPY --from=ort /ort/onnxruntime/capi/ /opt/onnxruntime/
COPY maps /srv/mrta/maps
COPY models /srv/mrta/models
ENV ORT_DYLIB_PATH=/opt/onnxruntime/libonnxruntime.so.1.31.1 \
    MRTA_HTTP=0.0.0.0:8080 \
    MRTA_GRPC=0.0.0.0:50051 \
    MRTA_MAPS_DIR=/srv/mrta/maps \
    MRTA_MODELS_DIR=/srv/mrta/models \
    MRTA_JSON_LOGS=true \
    MRTA_STORE=sqlite:///var/lib/mrta/mrta.db
# the embedded store's folder: mount a volume here, or set MRTA_STORE to a PostgreSQL URL
RUN mkdir -p /var/lib/mrta && chown mrta /var/lib/mrta
VOLUME /var/lib/mrta
USER mrta
EXPOSE 8080 50051
# ready: /readyz answers 200 (mrta health reads MRTA_HTTP)
HEALTHCHECK --interval=10s --timeout=2s CMD ["/usr/local/bin/mrta", "health"]
ENTRYPOINT ["/usr/local/bin/mrta", "serve"]
