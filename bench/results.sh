#!/usr/bin/env bash
# The tables of docs/RESULTS.md: every policy and bundled model on fixed instance sets.
#   bench/results.sh [OUT]        (default target/results; needs the benchmark maps)
# Each set is written once by `mrta scenario gen` (seed 2026); each (set, method) summary is
# cached as OUT/SET-METHOD.json, so a rerun only evaluates what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-target/results}
MAPS=${MRTA_BENCH_MAPS:-../shared/maps}
MRTA=./target/release/mrta
mkdir -p "$OUT"

# name | preset | map | robots
SETS="basic-maze|basic|maze-128-128-10|7
hard5-maze|basic|maze-128-128-10|5
hard4-maze|basic|maze-128-128-10|4
hard5-complex|basic|maze-128-128-2|5
payload15-den520d|payload|den520d|15
payload8-den520d|payload|den520d|8"

while IFS='|' read -r name preset map robots; do
  [ -d "$OUT/$name" ] || "$MRTA" scenario gen --preset "$preset" --map "$MAPS/$map.map" --fit 100x100 \
    --robots "$robots" --tasks 100 --count 100 --seed 2026 --out "$OUT/$name"
  methods="random edf nearest bigmrta"
  for card in models/*.json; do
    [ "$(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('payload_types', 1))" "$card")" = \
      "$([ "$preset" = payload ] && echo 6 || echo 1)" ] && methods="$methods $(basename "$card" .json)"
  done
  for m in $methods; do
    summary="$OUT/$name-$m.json"
    [ -s "$summary" ] && continue
    case $m in
      random|edf|nearest|bigmrta) "$MRTA" eval --policy "$m" "$OUT/$name" --csv "$OUT/$name-$m.csv" > "$summary.tmp" ;;
      *) "$MRTA" eval --policy e2an --model "models/$m.onnx" "$OUT/$name" --csv "$OUT/$name-$m.csv" > "$summary.tmp" ;;
    esac
    mv "$summary.tmp" "$summary"
  done
done <<< "$SETS"
python3 bench/table.py "$OUT"
