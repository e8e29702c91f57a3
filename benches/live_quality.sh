#!/usr/bin/env bash
# What a live `plan` session achieves when events come as a fleet sends them, with time between
# them to improve the plan (docs/BENCHMARKS.md, issue 39): `mrta loadtest --clock-ms-per-unit`
# plays each session in scaled real time (a robot reports idle when its task ends by the
# fleet's clock) against a fresh `mrta serve --store memory` with improvement on (the default)
# and off (--improve-cores 0), and the same instances (`mrta scenario gen`, same map, size and
# seed) are run offline by `mrta eval`: plan with 0, 10 and 100 ms of search per event, the
# rollout over the nearest tasks and the anytime solve at 1 s. Prints the mean share on time of
# each on the same instances. Needs a quiet machine: the search between events runs at idle
# priority, so any other load takes its core.
# Usage: benches/live_quality.sh [MS_PER_UNIT] [SESSIONS] [INSTANCES]   (after `cargo build --release`)
# The fleet's horizon is about 540 units (basic preset), so one session lasts MS_PER_UNIT * 0.54 s.
set -u
cd "$(dirname "$0")/.."
clock=${1:-20} sessions=${2:-2} count=${3:-8}
robots=${MRTA_BENCH_ROBOTS:-3} tasks=${MRTA_BENCH_TASKS:-100} seed=${MRTA_BENCH_SEED:-2026}
map=maze-100-c10
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
mrta=./target/release/mrta
serve() { # FLAGS...
  $mrta serve --http 127.0.0.1:18185 --grpc 127.0.0.1:15155 --store memory "$@" > "$scratch/server.log" 2>&1 &
  pid=$!
  until curl -sf localhost:18185/healthz >/dev/null; do sleep 0.2; done
}
# each worker runs sessions one after another: enough time for every instance once
rounds=$(( (count + sessions - 1) / sessions ))
duration=$(python3 -c "print(round($rounds * ($clock * 0.6 + 1) + 5))")
live() { # NAME FLAGS...
  local name=$1; shift
  serve "$@"
  $mrta loadtest --http http://127.0.0.1:18185 --map $map --robots "$robots" --tasks "$tasks" \
    --seed "$seed" --sessions "$sessions" --policy plan --clock-ms-per-unit "$clock" \
    --duration "$duration" --warmup 0 --json > "$scratch/$name.json" 2> "$scratch/$name.err" \
    || { cat "$scratch/$name.err"; exit 1; }
  kill "$pid"; wait "$pid" 2>/dev/null
}
echo "live: $sessions sessions at a time, $clock ms per unit of fleet time, $count instances of $robots/$tasks on $map (seed $seed)" >&2
live live-on
live live-off --improve-cores 0
$mrta scenario gen --preset basic --map maps/$map.map --robots "$robots" --tasks "$tasks" \
  --count "$count" --seed "$seed" --out "$scratch/set" > /dev/null
offline() { # NAME POLICY-ARGS...
  local name=$1; shift
  $mrta eval "$@" "$scratch/set" --csv "$scratch/$name.csv" > /dev/null 2> "$scratch/$name.err" || { cat "$scratch/$name.err"; exit 1; }
}
offline plan --policy plan
offline plan-10 --policy plan:improve_ms=10
offline plan-100 --policy plan:improve_ms=100
offline rollout-nearest --policy rollout:guide=nearest,k=6
offline anytime-1s --policy e2an-basic --budget-ms 1000
python3 - "$scratch" "$count" <<'PY'
import csv, json, sys
from statistics import fmean
scratch, count = sys.argv[1], int(sys.argv[2])
rows = {}
for name in ("live-on", "live-off"):
    r = json.load(open(f"{scratch}/{name}.json"))
    got = {}
    for x in r["on_time"]["instances"]:
        got.setdefault(x["instance"], x["on_time"])  # the first run of each instance
    rows[name] = (got, f'{r["errors"]} errors, event p99 {r["p99_ms"]:.2f} ms')
for name in ("plan", "plan-10", "plan-100", "rollout-nearest", "anytime-1s"):
    with open(f"{scratch}/{name}.csv") as f:
        got = {int(row["instance"].split("-")[1].split(".")[0]): float(row["weighted_success_rate"]) for row in csv.DictReader(f)}
    rows[name] = (got, "offline")
common = sorted(set.intersection(*(set(g) for g, _ in rows.values())))
print(f"{len(common)} instances of {count} finished live in every setting")
print("method\tmean on time\tnote")
for name, (got, note) in rows.items():
    print(f"{name}\t{fmean(got[k] for k in common):.4f}\t{note}")
PY
