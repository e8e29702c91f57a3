"""Issue 18's targets, judged from the cached results: on every hard cell (experiment 6) the
rollout policy at least the best of BiG-MRTA, the cell's E2AN model and OR-Tools 10 s, and a
point above it with p < 0.05 where that best is below 0.97; on every cell with searches the
anytime solve at 1 s at least OR-Tools 10 s, and at 100 ms at least the E2AN model."""

from __future__ import annotations

import numpy as np

from .catalogue import HARD, ROLLOUTS, Experiment
from .stats import paired_p

CLOSE_TO_ALL = 0.97  # at or above this best, matching it is enough


def _mean(r: dict, metric: str) -> float:
    return float(np.mean(r[metric]))


def rollout_verdict(results: dict, metric: str, reference: str, rollout: str = "rollout") -> str:
    """Whether a rollout policy meets its target on one cell, with the numbers."""
    rivals = {m: results[m] for m in ("bigmrta", reference, "ortools-10s") if m in results}
    if "ortools-10s" not in rivals:
        return "(no ortools-10s on this cell)"
    if rollout not in results:
        return "pending"
    best, r = max(rivals.items(), key=lambda kv: _mean(kv[1], metric))
    x, y = results[rollout][metric], r[metric]
    gap = 100 * (np.mean(x) - np.mean(y))
    p = paired_p(x, y)
    met = gap >= 0 if _mean(r, metric) >= CLOSE_TO_ALL else gap >= 1 and p is not None and p < 0.05
    p_text = "" if p is None else f", p {p:.2g}"
    return f"{'met' if met else '**not met**'}: {gap:+.2f} vs {best} {_mean(r, metric):.4f}{p_text}"


def at_least(results: dict, metric: str, method: str, rival: str, slack: float = 0.0) -> str:
    """Whether `method`'s mean is at least `rival`'s on one cell, or within `slack` points of it;
    where not, with the paired t-test's p, which says whether the shortfall is more than noise."""
    if rival not in results:
        return f"(no {rival} on this cell)"
    if method not in results:
        return "pending"
    gap = 100 * (_mean(results[method], metric) - _mean(results[rival], metric))
    if gap >= -slack - 1e-9:
        return f"met: {gap:+.2f}"
    p = paired_p(results[method][metric], results[rival][metric])
    return f"**not met**: {gap:+.2f}" + ("" if p is None else f", p {p:.2g}")


PLAN = "plan-10"  # the plan policy as a live session runs it, with search between events
# beside it, with a first search of 1 s: what a live session gets before its first event too
PLANS_JUDGED = (PLAN, "plan-1s-10")
PLAN_SLACK = 0.5  # points under the anytime solve at 1 s allowed on a hard cell


def plan_targets(exps: list[Experiment], data: dict[str, dict[str, dict]]) -> list[str]:
    """Issue 39's targets, a row per cell with plans: plan-10 (and plan-1s-10) within half a
    point of the anytime solve at 1 s on every hard cell, and at least the rollout over nearest
    on every cell."""
    heads = [
        f"{m} vs anytime 1 s (hard cells: within {PLAN_SLACK} points) | {m} vs rollout-nearest" for m in PLANS_JUDGED
    ]
    lines = ["| cell | " + " | ".join(heads) + " |", "| --- |" + " --- | --- |" * len(PLANS_JUDGED)]
    for exp in (e for e in exps if e.plans):
        for cell in exp.cells:
            r = data.get(cell.name, {})
            if not r:
                continue
            verdicts = []
            for m in PLANS_JUDGED:
                hard = exp.key == HARD
                anytime = at_least(r, cell.metric, m, "anytime-1s", PLAN_SLACK) if hard else "(not a hard cell)"
                verdicts += [anytime, at_least(r, cell.metric, m, "rollout-nearest")]
            lines.append(f"| {cell.name} | " + " | ".join(verdicts) + " |")
    return lines


def search_targets(exps: list[Experiment], data: dict[str, dict[str, dict]]) -> list[str]:
    """A row per cell with searches: each target met or not, with the gap in points."""
    rollouts = " | ".join(f"{m} vs the best of BiG-MRTA, E2AN, OR-Tools 10 s" for m in ROLLOUTS)
    lines = [
        f"| cell | {rollouts} | anytime 1 s vs OR-Tools 10 s | anytime 0.1 s vs E2AN |",
        "| --- |" + " --- |" * (len(ROLLOUTS) + 2),
    ]
    for exp in (e for e in exps if e.search):
        for cell in exp.cells:
            r = data.get(cell.name, {})
            if not r:
                continue
            hard = exp.key == HARD
            rollout = " | ".join(
                rollout_verdict(r, cell.metric, cell.reference, m) if hard else "(not a hard cell)" for m in ROLLOUTS
            )
            slow = at_least(r, cell.metric, "anytime-1s", "ortools-10s")
            fast = at_least(r, cell.metric, "anytime-0.1s", cell.reference)
            lines.append(f"| {cell.name} | {rollout} | {slow} | {fast} |")
    return lines


LEARNED = "e2an-scarce"  # the search-distilled model (issue 40)
LEARNED_ROLLOUT = "rollout-scarce"  # the rollout it guides
SCARCEST = ("hard3-complex", "hard3-room", "hard4-150")  # where it must be 3 points above BiG-MRTA
LEARNED_MARGIN = 3.0
STUDENT = "e2an-scarce-fast"  # its fast student: within STUDENT_SLACK points of it on the hard cells
STUDENT_SLACK = 1.0


def margin(results: dict, metric: str, method: str, rival: str, points: float) -> str:
    """Whether `method` is `points` above `rival` on one cell with a paired t-test p < 0.05."""
    if rival not in results:
        return f"(no {rival} on this cell)"
    if method not in results:
        return "pending"
    x, y = results[method][metric], results[rival][metric]
    gap, p = 100 * (np.mean(x) - np.mean(y)), paired_p(x, y)
    met = gap >= points and p is not None and p < 0.05
    return f"{'met' if met else '**not met**'}: {gap:+.2f}{'' if p is None else f', p {p:.2g}'}"


def learned_targets(exps: list[Experiment], data: dict[str, dict[str, dict]]) -> list[str]:
    """Issue 40's targets, a row per basic-preset cell: the learned greedy policy at least
    BiG-MRTA (3 points above it with p < 0.05 on the scarcest cells) and at least e2an-basic on
    the basic cells; the rollout it guides at least rollout-nearest, and its student within a
    point of it, on the hard cells."""
    head = f"| cell | {LEARNED} vs BiG-MRTA | {LEARNED} vs e2an-basic (basic cells) "
    head += f"| {LEARNED_ROLLOUT} vs rollout-nearest (hard cells) | {STUDENT} vs {LEARNED} (hard cells) |"
    lines = [head, "| --- | --- | --- | --- | --- |"]
    for exp in exps:
        for cell in (c for c in exp.cells if c.preset == "basic"):
            r = data.get(cell.name, {})
            if not r:
                continue
            m = cell.metric
            if cell.name in SCARCEST:
                big = margin(r, m, LEARNED, "bigmrta", LEARNED_MARGIN)
            else:
                big = at_least(r, m, LEARNED, "bigmrta")
            basic = at_least(r, m, LEARNED, "e2an-basic") if cell.name.startswith("basic-") else "(not a basic cell)"
            hard = student = "(not a hard cell)"
            if exp.key == HARD:
                hard = at_least(r, m, LEARNED_ROLLOUT, "rollout-nearest")
                student = at_least(r, m, STUDENT, LEARNED, STUDENT_SLACK)
            lines.append(f"| {cell.name} | {big} | {basic} | {hard} | {student} |")
    return lines
