#!/usr/bin/env bash
# Whether `budget_ms` is a budget (docs/BENCHMARKS.md, issue 34): `POST /v1/solve` timed by
# the client (curl) against a server started here, on the paper's setting (7 robots, 100
# tasks, maze-128-128-10 fitted to 100x100, from MRTA_BENCH_MAPS when present), on the bundled
# maze and on 100 robots / 1,000 tasks, with edf and the bundled model, budgets 100, 400 and
# 1,600 ms. The target: within the budget + 10% or + 20 ms, whichever is larger. Each instance
# is solved once without a budget first, so its distance fields are cached (a cold 100/1,000
# instance spends about 300 ms on its 1,100 fields before any search).
# Usage: benches/budget.sh   (after `cargo build --release`)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${MRTA_BIN:-target/release/mrta}
maps=${MRTA_BENCH_MAPS:-../shared/maps}
scratch=$(mktemp -d)
port=$((20000 + RANDOM % 20000))
$bin serve --http 127.0.0.1:$port --grpc 127.0.0.1:$((port + 1)) --store memory --maps-dir maps --models-dir models \
    >"$scratch/serve.log" 2>&1 &
server=$!
trap 'kill $server; rm -rf "$scratch"' EXIT
url=http://127.0.0.1:$port
until curl -sf $url/readyz >/dev/null; do sleep 0.2; done
request() { # name, map id, instance file
    python3 -c 'import json, sys; d = json.load(open(sys.argv[1])); d.pop("map"); d["map_id"] = sys.argv[2]; json.dump(d, sys.stdout)' \
        "$3" "$2" >"$scratch/$1.json"
}
$bin scenario gen --preset basic --map maps/maze-100-c10.map --robots 100 --tasks 1000 --count 1 --seed 1 \
    --out "$scratch/big" >/dev/null
request big-100x1000 maze-100-c10 "$scratch/big/instance-0000.json"
$bin scenario gen --preset basic --map maps/maze-100-c10.map --robots 7 --tasks 100 --count 1 --seed 2 \
    --out "$scratch/small" >/dev/null
request basic-7x100-maze100 maze-100-c10 "$scratch/small/instance-0000.json"
if [ -f "$maps/maze-128-128-10.map" ]; then
    $bin scenario gen --preset basic --map "$maps/maze-128-128-10.map" --fit 100x100 --robots 7 --tasks 100 \
        --count 1 --seed 3 --out "$scratch/paper" >/dev/null
    curl -sf -X POST "$url/v1/maps?id=maze-128-128-10" -H 'content-type: text/plain' \
        --data-binary @"$scratch/paper/map.map" >/dev/null
    request paper-7x100-maze128 maze-128-128-10 "$scratch/paper/instance-0000.json"
fi
echo "instance policy budget_ms client_ms ratio within attempts cancelled"
for name in big-100x1000 basic-7x100-maze100 paper-7x100-maze128; do
    [ -f "$scratch/$name.json" ] || continue
    for policy in edf e2an-basic; do
        for budget in 0 100 400 1600 100 400 1600; do
            python3 -c 'import json, sys; d = json.load(open(sys.argv[1])); d["policy"] = sys.argv[2]
b = float(sys.argv[3])
if b: d["budget_ms"] = b
json.dump(d, sys.stdout)' "$scratch/$name.json" $policy $budget >"$scratch/req.json"
            ms=$(curl -s -o "$scratch/out.json" -w '%{time_total}' -H 'content-type: application/json' \
                -X POST $url/v1/solve --data-binary @"$scratch/req.json")
            [ "$budget" = 0 ] && continue # the warm-up: fields cached
            python3 -c 'import json, sys
name, policy, budget, s = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4]) * 1e3
out = json.load(open(sys.argv[5]))["search"]
limit = max(budget * 1.1, budget + 20)
tried = ",".join(a["method"].split(":")[0].replace(" ", "") for a in out["attempts"])
given_up = ",".join(c["method"] for c in out["cancelled"]) or "-"
print(name, policy, int(budget), round(s, 1), round(s / budget, 3), "yes" if s <= limit else "NO", tried, given_up)
' $name $policy $budget "$ms" "$scratch/out.json"
        done
    done
done
