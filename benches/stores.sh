#!/usr/bin/env bash
# The cost of durability (docs/BENCHMARKS.md, issue 15 part 5): one fresh `mrta serve` per store,
# `mrta loadtest` against it, for edf and e2an-basic. PostgreSQL runs need a server URL in
# MRTA_BENCH_POSTGRES (e.g. the one `.ci/postgres` prints); each run gets a fresh database.
# MRTA_BENCH_PIN=1 pins the server to CPU 0 and the load test to CPU 1 (`taskset`), so the
# load generator does not take the server's cores; MRTA_BENCH_POLICIES picks the policies.
# Usage: benches/stores.sh [SECONDS]   (after `cargo build --release`)
set -u
cd "$(dirname "$0")/.."
seconds=${1:-20}
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
server_cpu=() load_cpu=()
if [ "${MRTA_BENCH_PIN:-0}" = 1 ]; then server_cpu=(taskset -c 0) load_cpu=(taskset -c 1); fi
stores="memory sqlite sqlite-normal${MRTA_BENCH_POSTGRES:+ postgres}"
for policy in ${MRTA_BENCH_POLICIES:-edf e2an-basic}; do
  for store in $stores; do
    rm -rf "$scratch/sq"
    case $store in
      memory) url=memory ;;
      sqlite) url="sqlite://$scratch/sq/mrta.db" ;;
      sqlite-normal) url="sqlite://$scratch/sq/mrta.db?synchronous=normal" ;;
      postgres)
        db=bench_$(date +%s%N)
        psql -q "$MRTA_BENCH_POSTGRES" -c "create database $db"
        url="${MRTA_BENCH_POSTGRES%/*}/$db" ;;
    esac
    "${server_cpu[@]}" ./target/release/mrta serve --http 127.0.0.1:18181 --grpc 127.0.0.1:15151 --store "$url" \
      > "$scratch/server.log" 2>&1 &
    pid=$!
    until curl -sf localhost:18181/healthz >/dev/null; do sleep 0.2; done
    echo "== $policy $store"
    "${load_cpu[@]}" ./target/release/mrta loadtest --http http://127.0.0.1:18181 --sessions 50 --rate 500 \
      --duration "$seconds" --warmup 3 --policy "$policy" 2>&1 | tail -3 | head -2
    kill $pid; wait $pid
  done
done
