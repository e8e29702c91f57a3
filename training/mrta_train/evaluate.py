"""Greedy evaluation of a checkpoint over instance folders, next to the Rust heuristics.

    python -m mrta_train.evaluate training/runs/cpu-basic/best.pt DIR [DIR ...] [--csv FILE]

Prints one JSON summary per folder in the shape `mrta eval` prints (success-rate median,
quartiles, mean, min, max); distances come from the instance files or `--table`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from .data import DistanceTable, load_instances
from .export import OnnxModel, load_weights
from .instances import instance_files
from .rollout import evaluate


def load_model(path: str | Path):
    """A checkpoint or weights file (.pt) as E2AN, or an exported .onnx through onnxruntime."""
    return OnnxModel(path) if str(path).endswith(".onnx") else load_weights(path)


def summary(rates: np.ndarray) -> dict:
    q1, med, q3 = np.quantile(rates, [0.25, 0.5, 0.75])
    return {
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "mean": float(rates.mean()),
        "min": float(rates.min()),
        "max": float(rates.max()),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="best.pt from mrta-train, or an exported .onnx")
    ap.add_argument("dirs", nargs="+", help="folders of instance-*.json")
    ap.add_argument("--table", help="distance table for instances without distances")
    ap.add_argument("--csv", help="write one row per instance")
    ap.add_argument("--name", default="e2an", help="policy name in the output")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    model = load_model(args.checkpoint)
    table = DistanceTable(args.table) if args.table else None
    rows = []
    for d in args.dirs:
        try:
            files = instance_files(d)
        except FileNotFoundError as e:
            ap.error(str(e))
        rates, rewards = evaluate(model, load_instances(files, table))
        rates, rewards = rates.numpy(), rewards.numpy()
        rows += [(Path(d).name, f.name, r, w) for f, r, w in zip(files, rates, rewards)]
        print(
            json.dumps(
                {
                    "policy": args.name,
                    "dir": d,
                    "instances": len(files),
                    "success_rate": summary(rates),
                    "reward": summary(rewards),
                }
            )
        )
    if args.csv:
        with open(args.csv, "w") as fh:
            fh.write("set,instance,success_rate,reward\n")
            fh.writelines(f"{s},{f},{r},{w}\n" for s, f, r, w in rows)


if __name__ == "__main__":
    main()
