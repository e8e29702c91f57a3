#!/usr/bin/env bash
# What improving plans between events costs the events (docs/BENCHMARKS.md, issue 39 part 2):
# one build, a fresh `mrta serve --store memory` per run, improvement off (--improve-cores 0)
# and on (the default) alternated round by round (off on, then on off), 50 live `plan`
# sessions over REST at a fixed rate (MRTA_BENCH_RATE, 400: part load, so that there is a
# spare core to improve on), then `--find-max` once per setting (MRTA_BENCH_RUNS runs per
# probe, 3: its probes vary from run to run in both settings). Each line: the events' p50
# and p99, throughput, errors, and the search time the server spent between events.
# Usage: benches/improve.sh [ROUNDS] [SECONDS]   (after `cargo build --release`)
set -u
cd "$(dirname "$0")/.."
rounds=${1:-3} seconds=${2:-10}
policy=${MRTA_BENCH_POLICY:-plan}
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
printf '[quotas]\nevents_per_s = 100000.0\nevents_burst = 100000.0\n' > "$scratch/config.toml"
serve() { # FLAGS...
  ./target/release/mrta serve --http 127.0.0.1:18184 --grpc 127.0.0.1:15154 --store memory \
    --config "$scratch/config.toml" "$@" > "$scratch/server.log" 2>&1 &
  pid=$!
  until curl -sf localhost:18184/healthz >/dev/null; do sleep 0.2; done
}
searched() {
  curl -s localhost:18184/metrics | awk '/^mrta_plan_search_seconds_total/ {s=$2} /^mrta_plan_search_installed_total/ {i=$2} END {printf "%.1f\t%d", s, i}'
}
flags() { if [ "$1" = off ]; then echo "--improve-cores 0"; fi; }
printf 'round\timprove\tp50_ms\tp99_ms\tevents_per_s\terrors\tsearch_s\tplans_installed\n'
for round in $(seq 1 "$rounds"); do
  if [ $((round % 2)) = 1 ]; then order="off on"; else order="on off"; fi
  for setting in $order; do
    # shellcheck disable=SC2046
    serve $(flags "$setting")
    ./target/release/mrta loadtest --http http://127.0.0.1:18184 --sessions 50 \
      --rate "${MRTA_BENCH_RATE:-400}" --duration "$seconds" --warmup 3 --policy "$policy" \
      --json > "$scratch/run.json" 2> "$scratch/run.err"
    python3 - "$round" "$setting" "$scratch/run.json" "$(searched)" <<'PY'
import json, sys
r = json.load(open(sys.argv[3]))
print("\t".join(sys.argv[1:3] + [f'{r["p50_ms"]:.2f}', f'{r["p99_ms"]:.2f}', f'{r["throughput_per_s"]:.0f}', str(r["errors"]), sys.argv[4]]))
PY
    kill "$pid"; wait "$pid" 2>/dev/null
  done
done
for setting in off on; do
  # shellcheck disable=SC2046
  serve $(flags "$setting")
  echo "== find-max, improvement $setting"
  ./target/release/mrta loadtest --http http://127.0.0.1:18184 --find-max --slo-p99-ms 25 \
    --policy "$policy" --duration 5 --warmup 2 --runs "${MRTA_BENCH_RUNS:-3}" --max-probes 8 --rate 500 2>&1 | tail -3
  kill "$pid"; wait "$pid" 2>/dev/null
done
