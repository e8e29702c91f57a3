"""Per-decision latency of the PyTorch model (eager, CPU) on given decision states: the
reference `mrta bench decision` compares its ONNX figures with.

    python -m mrta_train.bench --weights models/e2an-basic.pt --decisions DECISIONS.json DIR

DIR holds instance-*.json files with distances; DECISIONS.json lists, per instance, the
[robot, task] decisions of the episode to replay, so the states are the ones the caller timed.
One decision = the features (built from scratch, as the eager model has no cache) + one model
run + the mask. With more states than `--max-states`, evenly spaced ones are timed. Prints one
JSON object: p50_ms, p99_ms, mean_ms, states.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from .data import load_instances
from .env import Env
from .export import load_weights
from .features import build
from .instances import instance_files


def time_states(model, files: list[Path], decisions: list[list[list[int]]], max_states: int) -> list[float]:
    total = sum(len(d) for d in decisions)
    every = max(1, -(-total // max_states))  # ceil
    times, k = [], 0
    for path, episode in zip(files, decisions):
        env = Env(load_instances([path]))
        for robot_want, task in episode:
            timed = k % every == 0
            start = time.perf_counter()
            robot, mask, done = env.decision()
            if timed:
                f = build(env, robot, mask)
                with torch.no_grad():
                    model(f.robot_x, f.task_x, f.edge_x, f.edge_mask, f.action_mask, f.robot)
                times.append((time.perf_counter() - start) * 1e3)
            if int(robot[0]) != robot_want:
                raise SystemExit(
                    f"{path}: decision {k}: robot {int(robot[0])} decides here, the file says {robot_want}"
                )
            env.step(robot, torch.tensor([task]), done)
            k += 1
    return times


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="folder of instance-*.json files with distances")
    ap.add_argument("--weights", required=True, help="NAME.pt beside the model (or a trainer checkpoint)")
    ap.add_argument("--decisions", required=True, help="JSON: per instance, the [robot, task] decisions")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-states", type=int, default=300)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        files = instance_files(args.dir)
    except FileNotFoundError as e:
        ap.error(str(e))
    decisions = json.loads(Path(args.decisions).read_text())
    if len(files) != len(decisions):
        ap.error(f"{len(files)} instance files but decisions for {len(decisions)} episodes")
    times = np.array(time_states(load_weights(args.weights), files, decisions, args.max_states))
    print(
        json.dumps(
            {
                "p50_ms": float(np.median(times)),
                "p99_ms": float(np.quantile(times, 0.99)),
                "mean_ms": float(times.mean()),
                "states": len(times),
                "threads": args.threads,
            }
        )
    )


if __name__ == "__main__":
    main()
