"""The box plots of the report: one figure per experiment, a panel per cell, the success rate
(weighted where the cell's tasks have priorities) of every method over the cell's instances (the
reference model orange, other models purple)."""

from __future__ import annotations

from pathlib import Path

from ..presets import HEURISTICS
from .catalogue import Experiment, order


def box_plot(exp: Experiment, data: dict[str, dict[str, dict]], path: Path) -> None:
    """Writes the experiment's figure to `path`; nothing when none of its cells has results."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [c for c in exp.cells if data.get(c.name)]
    if not cells:
        return
    fig, axes = plt.subplots(1, len(cells), figsize=(max(5.0, 4.2 * len(cells)), 4.2), squeeze=False)
    for ax, cell in zip(axes[0], cells):
        results = {m: r for m, r in data[cell.name].items() if "skipped" not in r}
        names = order(list(results))
        box = ax.boxplot([results[m][cell.metric] for m in names], patch_artist=True)
        for patch, m in zip(box["boxes"], names):
            patch.set_facecolor("#d95f02" if m == cell.reference else "#7570b3" if m not in HEURISTICS else "#bbbbbb")
        ax.set_xticks(range(1, len(names) + 1), names, rotation=60, ha="right", fontsize=7)
        ax.set_title(f"{cell.name} ({cell.robots}/{cell.tasks})", fontsize=9)
        ax.set_ylabel(cell.metric.replace("_", " "), fontsize=8)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Experiment {exp.key}: {exp.title}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
