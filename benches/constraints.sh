#!/usr/bin/env bash
# What task constraints cost a decision (docs/BENCHMARKS.md, issue 21): experiment 8's 100
# instances written twice from one seed, plain and with robots lists and priorities (the same
# robots, tasks and distances), and `mrta eval` decisions per second of each policy on both, two
# rounds alternating. Maps from MRTA_BENCH_MAPS (../shared/maps); the model's ONNX Runtime as
# for `make run`. Usage: benches/constraints.sh   (after `cargo build --release`)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${MRTA_BIN:-target/release/mrta}
map=${MRTA_BENCH_MAPS:-../shared/maps}/maze-128-128-10.map
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
gen="scenario gen --preset basic --map $map --fit 100x100 --robots 7 --tasks 100 --count 100 --seed 2026 --with-distances"
$bin $gen --out "$scratch/plain" >/dev/null
$bin $gen --allowed-share 0.3 --allowed-max 3 --priorities 1,2,5 --out "$scratch/constrained" >/dev/null
echo "round policy set decisions_per_s success weighted_success"
for round in 1 2; do
    for policy in edf bigmrta e2an-basic rollout; do
        for set in plain constrained; do
            $bin eval --policy $policy "$scratch/$set" 2>/dev/null | python3 -c '
import json, sys
s = json.load(sys.stdin)
print(sys.argv[1], s["decisions_per_second"].__round__(1), s["success_rate"]["mean"], s["weighted_success_rate"]["mean"].__round__(4))
' "$round $policy $set"
        done
    done
done
