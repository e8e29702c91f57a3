"""Markdown tables from the summaries bench/results.sh writes: one table per instance set."""

import json
import sys
from pathlib import Path

HEURISTICS = ["random", "edf", "nearest", "bigmrta"]


def main(out: str) -> None:
    root = Path(out)
    sets: dict[str, dict[str, dict]] = {}
    # a set is a folder of instances; its summaries are SET-METHOD.json beside it (no set name
    # is another's prefix followed by a dash)
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        for f in sorted(root.glob(f"{d.name}-*.json")):
            sets.setdefault(d.name, {})[f.stem[len(d.name) + 1 :]] = json.loads(f.read_text())
    for name, methods in sets.items():
        print(f"### {name}\n")
        print("| method | median | q1 | q3 | mean | min | max | decisions/s |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        order = [m for m in HEURISTICS if m in methods] + sorted(m for m in methods if m not in HEURISTICS)
        for m in order:
            s = methods[m]["success_rate"]
            label = m if m in HEURISTICS else f"**{m}**"
            print(f"| {label} | {s['median']:.3f} | {s['q1']:.3f} | {s['q3']:.3f} | {s['mean']:.4f} | "
                  f"{s['min']:.3f} | {s['max']:.3f} | {methods[m]['decisions_per_second']:,.0f} |")
        print()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "target/results")
