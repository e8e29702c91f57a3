"""`mrta-eval --check`: the bounded run CI asserts on. The first 3 instances of a few cells (the
full run's own instances: the same generator and seeds), every heuristic and model, the
rollouts, the anytime solve and OR-Tools at 1 s, each compared with what the full
run recorded in results/ for the same instances: the same success rates for the methods that
decide without a clock, within TIMED_TOLERANCE for those that run against one. `mrta eval` and
`mrta replay` validate every schedule on the way (an invalid one ends the run)."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from statistics import fmean

from ..paths import REPO
from .catalogue import EXPERIMENTS, Experiment
from .runner import Settings, evaluate, load, methods_for

# one cell of each kind: the training setting, a scarce fleet, the payload preset, task constraints
CELLS = ("basic-maze", "hard3-complex", "payload15-den520d", "constrained-maze")
# mean success rate over the instances, of methods whose result depends on the wall clock
TIMED_TOLERANCE = 0.06
# ONNX Runtime's float sums may differ in the last bits on another CPU: a near tie can flip
MODEL_TOLERANCE = 0.01


def settings(out: Path, mrta: Path, maps: Path, jobs: int) -> Settings:
    return Settings(out, True, mrta, maps, 3, [1.0], 5.0, skip_slow=True, jobs=jobs, anytime=(1.0,))


def experiments() -> list[Experiment]:
    exps = [dataclasses.replace(e, cells=[c for c in e.cells if c.name in CELLS]) for e in EXPERIMENTS]
    return [e for e in exps if e.cells]


def tolerance(method: str) -> float:
    if method.startswith(("anytime", "ortools", "pyvrp", "milp", "plan")):
        return TIMED_TOLERANCE
    if method.startswith(("e2an", "ffe", "ffd", "cam", "capam", "rollout")):
        return MODEL_TOLERANCE
    return 0.0


def compare(s: Settings, recorded: Path) -> list[str]:
    """Every checked (cell, method) against the recorded figures; the failures, as lines."""
    failures = []
    for exp in experiments():
        for cell in exp.cells:
            ran = load(cell, s)
            for method in methods_for(exp, cell, s):
                if method.startswith("milp") or method not in ran:
                    continue
                ref_file = recorded / "cells" / cell.name / f"{method}.json"
                if not ref_file.exists():
                    failures.append(f"{cell.name} {method}: nothing recorded in {ref_file}")
                    continue
                ref = json.loads(ref_file.read_text())
                was = dict(zip(ref["instances"], ref["success_rate"]))
                got = dict(zip(ran[method]["instances"], ran[method]["success_rate"]))
                missing = [i for i in got if i not in was]
                if missing:
                    failures.append(f"{cell.name} {method}: {missing} not recorded")
                    continue
                now, then = fmean(got.values()), fmean(was[i] for i in got)
                ok = abs(now - then) <= tolerance(method) + 1e-9
                print(f"{'ok  ' if ok else 'FAIL'} {cell.name:18} {method:24} {now:.4f} (recorded {then:.4f})")
                if not ok:
                    failures.append(
                        f"{cell.name} {method}: {now:.4f}, recorded {then:.4f} (tolerance {tolerance(method)})"
                    )
    return failures


def check(out: Path, mrta: Path, maps: Path, jobs: int) -> None:
    s = settings(out, mrta, maps, jobs)
    evaluate(experiments(), s)
    failures = compare(s, REPO / "results")
    if failures:
        raise SystemExit("error: the check run disagrees with results/:\n  " + "\n  ".join(failures))
    print(f"check: every method on {len(CELLS)} cells agrees with results/", file=sys.stderr)
