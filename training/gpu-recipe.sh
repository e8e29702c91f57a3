#!/usr/bin/env bash
# The GPU recipe: the paper's schedule (training/configs/gpu-paper.json: hidden 128, 100
# epochs x 10,000 instances, REINFORCE with a greedy rollout baseline, lr 1e-4, no warm start)
# for as long as one device session allows, resumed from training/runs/gpu-paper/last.pt.
#
# Through the device tool (a GPU machine with no network; it gets a copy of the working tree):
#   run --carry target/release/mrta --carry training/runs/gpu-paper \
#       'bash training/gpu-recipe.sh && cp -r training/runs/gpu-paper "$OUT/"'
# then copy the returned gpu-paper/ back to training/runs/ and run it again next session.
# Needs python3 with torch (CUDA), numpy, scipy, tqdm on that machine: it cannot install them.
set -euo pipefail
cd "$(dirname "$0")/.."
MAPS=${MRTA_BENCH_MAPS:-../shared/maps}
MRTA=${MRTA_BIN:-target/release/mrta}
python3 -c "import torch, numpy, scipy, tqdm; assert torch.cuda.is_available(), 'no CUDA device'" \
  || { echo "gpu-recipe: needs python3 with torch (CUDA), numpy, scipy and tqdm" >&2; exit 2; }
# the distance table and validation sets are made here (too big to carry)
if [ ! -f data/maze-128-128-10@100/distances.npy ]; then
  "$MRTA" maps distances "$MAPS/maze-128-128-10.map" --fit 100x100 --out data/maze-128-128-10@100
  "$MRTA" scenario gen --preset basic --map data/maze-128-128-10@100/map.map --robots 7 --tasks 100 --count 128 --seed 7001 --out data/val/basic7-maze10 --with-distances
  "$MRTA" scenario gen --preset basic --map "$MAPS/maze-128-128-2.map" --fit 100x100 --robots 5 --tasks 100 --count 128 --seed 7002 --out data/val/hard5-maze2 --with-distances
fi
PYTHONPATH=training python3 -m mrta_train.train --config training/configs/gpu-paper.json
