"""Experiment 7: per-decision latency and memory of every basic policy and of the rollout policy
(`mrta bench decision` on the benchmark maze at each of SCALES, cached as
computation/METHOD-RxT.json), and its table, where the solvers' rows are their wall time per
instance on the cells of the same scales."""

from __future__ import annotations

import json
import sys

import numpy as np

from ..presets import HEURISTICS
from .catalogue import MAZE, ROLLOUTS, SCALE_CELLS, SCALES, models_for, order, policy_args
from .runner import Settings, run


def computation(s: Settings) -> None:
    """`mrta bench decision` for every basic policy at every scale (cached)."""
    folder = s.out / "computation"
    folder.mkdir(parents=True, exist_ok=True)
    for robots, tasks in SCALES:
        for m in [*HEURISTICS, *models_for("basic"), *ROLLOUTS]:
            out = folder / f"{m}-{robots}x{tasks}.json"
            if out.exists():
                continue
            print(f"[computation] {m} {robots}/{tasks}", file=sys.stderr, flush=True)
            episodes = 1 if s.quick else 3
            text = run([s.mrta, "bench", "decision", *policy_args(m), "--robots", robots, "--tasks", tasks,
                        "--map", s.map_file(MAZE), "--episodes", episodes, "--json"])  # fmt: skip
            out.write_text(text)


def computation_table(s: Settings, data: dict[str, dict[str, dict]]) -> list[str]:
    """Markdown rows: p50 / p99 ms and peak RSS per policy and scale, then the solvers' rows."""
    folder = s.out / "computation"
    rows = {f.stem: json.loads(f.read_text()) for f in sorted(folder.glob("*.json"))} if folder.is_dir() else {}
    if not rows:
        return ["(not run yet)"]
    head = "| method | " + " | ".join(f"{r}/{t} p50 / p99 ms, RSS MB" for r, t in SCALES) + " |"
    lines = [head, "| --- |" + " --- |" * len(SCALES)]
    for m in order(sorted({k.rsplit("-", 1)[0] for k in rows})):
        cells = []
        for r, t in SCALES:
            x = rows.get(f"{m}-{r}x{t}")
            cells.append("" if x is None else f"{x['p50_ms']:.3g} / {x['p99_ms']:.3g}, {x['peak_rss_mb']:.0f}")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    # the solvers plan a whole instance at once: their mean wall time per instance instead
    solvers = sorted({m for c in SCALE_CELLS.values() for m, r in data.get(c, {}).items() if "solver_wall_s" in r})
    for m in solvers:
        cells = []
        for scale in SCALES:
            r = data.get(SCALE_CELLS[scale], {}).get(m)
            if r is None or "solver_wall_s" not in r:
                cells.append("")
                continue
            rss = [x for x in r.get("rss_mb", []) if x]
            cells.append(f"{np.mean(r['solver_wall_s']):.3g} s per instance" + (f", {max(rss):.0f}" if rss else ""))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines
