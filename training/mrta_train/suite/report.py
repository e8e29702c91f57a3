"""The report: per-cell tables with paired t-tests against the cell's reference E2AN model, the
ablation table (experiment 5), the computation table (experiment 7) and the box plots, written
as RESULTS.md from the cached results."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from .catalogue import EXPERIMENTS, PLANS, ROLLOUTS, SEED, Cell, Experiment, anytime_seconds, order
from .claims import paper_claims
from .computation import computation_table
from .plots import box_plot
from .runner import Settings, head_commit, load, machine, methods_for
from .stats import paired_p
from .targets import learned_targets, plan_targets, search_targets


def cell_table(cell: Cell, results: dict[str, dict], expected: list[str]) -> list[str]:
    """One row per method: the cell's metric (the success rate, or the weighted one where tasks
    have priorities, with the plain mean beside it) and the paired t-test against the reference."""
    ref = results.get(cell.reference)
    key = cell.metric
    weighted = key != "success_rate"
    head = "| method | weighted median" if weighted else "| method | median"
    extra_head = " | unweighted mean" if weighted else ""
    lines = [
        f"{head} | IQR | mean | min | p vs {cell.reference}{extra_head} | wall per instance |",
        "| --- | --- | --- | --- | --- | --- | --- |" + (" --- |" if weighted else ""),
    ]
    for m in order(list(results)):
        r = results[m]
        if "skipped" in r:
            lines.append(f"| {m} | not run: {r['skipped']} | | | | |{' |' if weighted else ''} |")
            continue
        x = np.asarray(r[key])
        q1, med, q3 = np.quantile(x, [0.25, 0.5, 0.75])
        if ref is None or m == cell.reference:
            p = "" if m == cell.reference else "n/a"
        else:
            pv = paired_p(ref[key], r[key])
            p = "n/a" if pv is None else (f"**{pv:.2g}**" if pv < 0.05 else f"{pv:.2g}")
        wall = np.mean(r.get("solver_wall_s") or np.asarray(r["ms"]) / 1e3)
        name = f"**{m}**" if m == cell.reference else m
        extra = ""
        if "gap" in r:
            extra = f" (gap mean {np.mean(r['gap']):.3f})"
        plain = f" {np.mean(r['success_rate']):.4f} |" if weighted else ""
        lines.append(
            f"| {name}{extra} | {med:.3f} | {q1:.3f}-{q3:.3f} | {x.mean():.4f} | {x.min():.3f} | {p} |{plain}"
            f" {wall:.3g} s |"
        )
    for m in expected:
        if m not in results:
            lines.append(f"| {m} | pending: not run yet | | | | |{' |' if weighted else ''} |")
    return lines


def search_table(exps: list[Experiment], data: dict[str, dict[str, dict]]) -> list[str]:
    """The searches (the rollout policy, the plan policy, the anytime solve) against BiG-MRTA,
    the cell's E2AN model, the routing solvers (OR-Tools at its longest budgets, PyVRP 10 s,
    VROOM), the rollout over nearest and the anytime solve at 1 s: the mean of the cell's metric and the difference in points, with the
    paired t-test's p."""
    rivals = [
        "bigmrta",
        "reference",
        "ortools-10s",
        "ortools-30s",
        "pyvrp-10s",
        "vroom",
        "rollout-nearest",
        "anytime-1s",
    ]
    lines = [
        "| cell | method | mean | " + " | ".join(f"vs {r}" for r in rivals) + " |",
        "| --- | --- | --- |" + " --- |" * len(rivals),
    ]
    for exp in (e for e in exps if e.search or e.plans):
        for cell in exp.cells:
            r = data.get(cell.name, {})
            key = cell.metric
            searches = [m for m in r if m in ROLLOUTS or m in PLANS or anytime_seconds(m) is not None]
            for m in order(searches):
                x = r[m][key]
                cells = []
                for rival in rivals:
                    y = r.get(cell.reference if rival == "reference" else rival)
                    if y is None or rival == m or len(y.get(key, [])) != len(x):
                        cells.append("")
                        continue
                    diff = 100 * (np.mean(x) - np.mean(y[key]))
                    p = paired_p(x, y[key])
                    p_text = "" if p is None else (f", **p {p:.2g}**" if p < 0.05 else f", p {p:.2g}")
                    cells.append(f"{diff:+.2f}{p_text}")
                lines.append(f"| {cell.name} | {m} | {np.mean(x):.4f} | " + " | ".join(cells) + " |")
    return lines


def ablation_table(exps: list[Experiment], data: dict[str, dict[str, dict]]) -> list[str]:
    """E2AN against FFE and FFD trained on the same preset (e2an-basic vs ffe-basic, ...)."""
    lines = [
        "| cell | E2AN | FFE | FFD | p (E2AN vs FFE) | p (E2AN vs FFD) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for exp in exps:
        for cell in exp.cells:
            r = data.get(cell.name, {})
            ref = cell.reference
            if ref not in r:
                continue
            ffe, ffd = f"ffe-{cell.preset}", f"ffd-{cell.preset}"
            means = " | ".join(f"{np.mean(r[m]['success_rate']):.4f}" if m in r else "n/a" for m in (ref, ffe, ffd))
            ps = " | ".join(
                f"{paired_p(r[ref]['success_rate'], r[m]['success_rate']):.2g}" if m in r else "n/a" for m in (ffe, ffd)
            )
            lines.append(f"| {cell.name} ({cell.preset}) | {means} | {ps} |")
    return lines


def report(exps: list[Experiment], s: Settings, md: Path, figures: Path) -> None:
    data = {c.name: load(c, s) for e in EXPERIMENTS for c in e.cells}
    # a cache fills over several runs (and sessions): say which commits its results came from
    made = sorted({r["commit"] for cell in data.values() for r in cell.values() if r.get("commit")})
    # and which machines, where a result records it (older ones do not)
    machines = sorted({r["machine"] for cell in data.values() for r in cell.values() if r.get("machine")})
    rel = os.path.relpath(figures, md.parent)
    out = [
        "# Results",
        "",
        f"Produced by `mrta-eval{' --quick' if s.quick else ''}` (`make eval`) at commit `{head_commit()}` "
        + (f"from results computed at {', '.join(f'`{c}`' for c in made)} " if made else "")
        + "(each result records its commit"
        + (f"; the newer their machine: {'; '.join(machines)}" if machines else "")
        + f"), written on {machine()}; wall times compare within a cell, not across sessions. Every cell is a folder of "
        "instances written by `mrta scenario gen "
        f"--preset P --map MAP --fit 100x100 --robots R --tasks T --count {s.count} --seed {SEED} "
        "--with-distances`; heuristics and models run in the Rust simulator (`mrta eval`, models through "
        "ONNX Runtime on the CPU, greedy); the reference solvers' plans are scored by the same simulator "
        "(`mrta replay`: each robot does its plan, tasks a plan leaves out are appended afterwards by "
        "earliest deadline to the robot free first), and every schedule is re-validated.",
        "",
        (
            "Success rate = tasks finished by their deadline / all tasks, per instance. p = two-sided paired "
            "t-test over the cell's instances of the reference E2AN model against each method (bold when < "
            "0.05; 1 when the two never differ). Wall = time per instance (the solver's own time for the "
            "reference solvers; the whole episode for policies)."
        ),
        "",
        (
            "Reference solvers, one thread each. The routing solvers a user would otherwise pick solve the same "
            "formulation (training/mrta_train/formulation.py): each robot its own routing profile whose arcs "
            "cost travel plus that robot's service time at the destination, so arriving is finishing and the "
            "deadline is a hard latest time; open routes; every task optional, dropping one costing its "
            "priority above any travel. OR-Tools (`ortools-Ts`): a disjunction per task, parallel cheapest "
            "insertion, then guided local search for the whole budget. PyVRP 0.14 (`pyvrp-Ts`): iterated local "
            "search for the whole budget, seed 2026, tasks as optional clients with a prize. VROOM 1.15 "
            "(`vroom`): its default exploration level (5), tasks as jobs with a time window, who may take "
            "a task as a skill, no time limit. The CLIP-MRTA MILP on HiGHS under a time limit, scored by "
            "its best incumbent, with gap = (dual bound - incumbent) / bound in tasks, built only where it "
            f"has at most {s.milp_rows:,} rows."
        ),
        "",
    ]
    if s.maps is None:
        out += [
            (
                "**Smoke run: the benchmark maps were absent, so bundled maps stood in for them. These "
                "figures say nothing about the paper's maps.**"
            ),
            "",
        ]
    for exp in exps:
        out += [f"## Experiment {exp.key}: {exp.title}", "", exp.about, ""]
        for cell in exp.cells:
            if not data.get(cell.name):
                continue
            scarce = f" (scarcest type at {cell.scarcest} robots)" if cell.scarcest else ""
            out += [f"### {cell.name}: {cell.preset} {cell.robots}/{cell.tasks} on {cell.map}{scarce}", ""]
            out += cell_table(cell, data[cell.name], methods_for(exp, cell, s)) + [""]
        fig = figures / f"experiment-{exp.key}.png"
        box_plot(exp, data, fig)
        if fig.exists():
            out += [f"![Experiment {exp.key}]({rel}/{fig.name})", ""]
    out += [
        "## Beyond greedy: the rollout policy, the plan policy and the anytime solve",
        "",
        (
            "`rollout` is the rollout policy with its defaults (the cell's E2AN model as the guide, 4 "
            "candidates per decision, each played out by BiG-MRTA); `rollout-nearest` is "
            "`rollout:guide=nearest,k=6`, the nearest tasks as the candidates, 6 of them; `rollout-scarce` is "
            "`rollout:guide=e2an-scarce,k=6`, the 6 candidates the search-distilled model ranks first (basic "
            "cells); `anytime-Ts` is "
            "`mrta eval --budget-ms` guided by the cell's E2AN model: its greedy schedule, BiG-MRTA's and EDF's "
            "episodes, rollouts with more candidates in the first half of the budget, then local search on the "
            "task sequences; `plan` is the plan policy (a schedule searched in 200 ms at the first decision, "
            "then followed and repaired), `plan-10` and `plan-100` the same with 10 ms and 100 ms more search "
            "before each later decision, what a live session gets between events, and `plan-1s-10` plan-10 with "
            "a first search of 1 s (`plan:budget_ms=1000,improve_ms=10`). Each column is the mean difference "
            "in points of success rate (weighted, in experiment 8) against that method on the same instances "
            "(positive: the search is ahead), with the paired t-test's p (bold when < 0.05); reference = the "
            "cell's E2AN model."
        ),
        "",
        *search_table(exps, data),
        "",
        "Issue 18's targets on these results (gaps in points; pending: a row not run yet):",
        "",
        *search_targets(exps, data),
        "",
        (
            "Where a rollout policy falls short, the fleet is scarcest (3 robots per 100 tasks, 4 per 150): "
            "a fifth or more of the tasks cannot be done, and which ones to give up is a choice about the "
            "whole schedule. A rollout looks one decision ahead and plays the rest greedily (BiG-MRTA), so it "
            "cannot make that choice as well as 10 s of OR-Tools' guided local search over whole routes. "
            "Better candidates narrow the gap (rollout-nearest: the nearest tasks rank better than the model, "
            "trained on 4 to 7 robots, ranks them; more than 8 candidates gain nothing: docs/BENCHMARKS.md, "
            "'The guide on scarce fleets'); the anytime solve, which adds local search on whole sequences, "
            "is at or above OR-Tools 10 s on these cells."
        ),
        "",
        "Issue 39's targets for the plan policy (gaps in points; pending: a row not run yet):",
        "",
        *plan_targets(exps, data),
        "",
        (
            "Issue 40's targets for the search-distilled model `e2an-scarce` (E2AN trained to imitate the "
            "plan policy's schedules, training/configs/cpu-scarce.json) and the rollout it guides "
            "(`rollout-scarce`: `rollout:guide=e2an-scarce,k=6`), and its fast student `e2an-scarce-fast` "
            "(training/configs/cpu-scarce-fast.json, allowed a point under it); gaps in points, p of the "
            "paired t-test where a margin is asked:"
        ),
        "",
        *learned_targets(exps, data),
        "",
        "## The paper's claims, measured here",
        "",
        (
            "The paper ranks E2AN > CAM > CapAM > BiG-MRTA ≈ CLIP > RD in its own setting. Each claim below "
            "is checked on every basic-preset cell of experiments 1, 2, 3 and 6 (paired t-tests, p < 0.05)."
        ),
        "",
        *paper_claims(data),
        "",
        "## Experiment 5: ablations (E2AN vs FFE vs FFD)",
        "",
        (
            "Mean success rate of E2AN and its ablations on every cell above, each trained on the cell's "
            "preset with the same recipe and budget (basic: e2an-basic, ffe-basic, ffd-basic; payload: "
            "e2an-payload, ffe-payload, ffd-payload), with paired t-tests."
        ),
        "",
        *ablation_table(exps, data),
        "",
    ]
    out += [
        "## Experiment 7: computation",
        "",
        (
            "Per-decision latency (p50 / p99 over whole episodes, one thread, features + model + mask) "
            "and the process's peak memory, from `mrta bench decision` on the benchmark maze (timed "
            "while the rest of the suite ran, so read them as upper bounds; quiet-machine figures are in "
            "[BENCHMARKS.md](BENCHMARKS.md)). The solvers plan whole instances: their rows are the mean wall "
            "time per instance and the solver process's peak memory."
        ),
        "",
        *computation_table(s, data),
        "",
    ]
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text("\n".join(out))
    print(f"wrote {md} and {figures}/", file=sys.stderr)
