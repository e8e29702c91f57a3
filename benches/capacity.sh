#!/usr/bin/env bash
# The capacity at a latency SLO (docs/BENCHMARKS.md, issue 17 part 2): one fresh
# `mrta serve --store memory` per configuration, and `mrta loadtest --find-max` against it.
# A configuration is "POLICY SERVE-FLAGS...", one per line of MRTA_BENCH_CONFIGS; by default
# e2an-basic with batching on (the default) and off (--batch-max 1), and edf. The tenant's
# event quota is raised so that it does not cap edf. MRTA_BENCH_RATE is the first probe's rate
# (200). Extra arguments go to every loadtest (e.g. --create-rate 2).
# Usage: benches/capacity.sh [LOADTEST-ARGS...]   (after `cargo build --release`)
set -u
cd "$(dirname "$0")/.."
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
printf '[quotas]\nevents_per_s = 100000.0\nevents_burst = 100000.0\n' > "$scratch/config.toml"
configs=${MRTA_BENCH_CONFIGS:-"e2an-basic
e2an-basic --batch-max 1
edf"}
while read -r policy flags; do
  # shellcheck disable=SC2086
  ./target/release/mrta serve --http 127.0.0.1:18182 --grpc 127.0.0.1:15152 --store memory \
    --config "$scratch/config.toml" $flags > "$scratch/server.log" 2>&1 &
  pid=$!
  until curl -sf localhost:18182/healthz >/dev/null; do sleep 0.2; done
  echo "== $policy $flags"
  ./target/release/mrta loadtest --http http://127.0.0.1:18182 --find-max --slo-p99-ms 25 \
    --policy "$policy" --duration 10 --warmup 3 --rate "${MRTA_BENCH_RATE:-200}" "$@" 2>&1 | tail -4
  curl -s localhost:18182/metrics | grep -E '^mrta_inference_batch_size_(sum|count)' | tr '\n' ' '
  echo
  kill $pid; wait $pid
done <<< "$configs"
