#!/usr/bin/env bash
# The cost of the request metrics and spans (docs/BENCHMARKS.md, issue 38): two builds of
# `mrta serve` alternated on the same load, round by round (A B, then B A), each a fresh
# `--store memory` server with the tenant's quotas raised (events, and sessions: a client
# before 905ae12 leaves its gRPC sessions behind), driven by one load-test client
# (CLIENT, the newer build's `mrta`). The rate is offered above what the machine answers, so
# the events answered per second are the server's throughput; p50 and p99 come with it.
# MRTA_BENCH_RATE (20000), MRTA_BENCH_POLICY (edf), MRTA_BENCH_TRANSPORTS ("rest grpc").
# Usage: benches/observability.sh OLD-MRTA NEW-MRTA [ROUNDS] [SECONDS]   (release builds)
set -u
cd "$(dirname "$0")/.."
old=$1 new=$2 rounds=${3:-3} seconds=${4:-10}
client=$new
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
printf "[quotas]\nsessions = 1000000\nevents_per_s = 1000000.0\nevents_burst = 1000000.0\n" > "$scratch/config.toml"
printf 'round\ttransport\tbuild\tevents_per_s\tp50_ms\tp99_ms\terrors\n'
one() { # BUILD-NAME BINARY TRANSPORT ROUND
  "$2" serve --http 127.0.0.1:18183 --grpc 127.0.0.1:15153 --store memory \
    --config "$scratch/config.toml" > "$scratch/server.log" 2>&1 &
  local pid=$! grpc=()
  until curl -sf localhost:18183/healthz >/dev/null; do sleep 0.2; done
  [ "$3" = grpc ] && grpc=(--grpc http://127.0.0.1:15153)
  "$client" loadtest --http http://127.0.0.1:18183 "${grpc[@]}" --sessions 50 \
    --rate "${MRTA_BENCH_RATE:-20000}" --duration "$seconds" --warmup 3 \
    --policy "${MRTA_BENCH_POLICY:-edf}" --json > "$scratch/run.json" 2> "$scratch/run.err"
  python3 - "$4" "$3" "$1" "$scratch/run.json" <<'EOF'
import json, sys
r = json.load(open(sys.argv[4]))
print("\t".join(sys.argv[1:4] + [f'{r["throughput_per_s"]:.0f}', f'{r["p50_ms"]:.2f}', f'{r["p99_ms"]:.2f}', str(r["errors"])]))
EOF
  kill "$pid"; wait "$pid"
}
for round in $(seq 1 "$rounds"); do
  for transport in ${MRTA_BENCH_TRANSPORTS:-rest grpc}; do
    if [ $((round % 2)) = 1 ]; then order="old new"; else order="new old"; fi
    for build in $order; do
      if [ "$build" = old ]; then one old "$old" "$transport" "$round"; else one new "$new" "$transport" "$round"; fi
    done
  done
done
