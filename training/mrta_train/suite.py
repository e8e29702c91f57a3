"""The evaluation suite: the paper's experiments, every method on the same fixed instances.

    mrta-eval [--quick] [--only 1,3] [--out DIR] [--report-only]

Each cell (a preset, a map, a fleet size) is a folder of instances written once by
`mrta scenario gen` with a recorded seed. Heuristics and the learned models run through the
Rust simulator (`mrta eval`); the reference solvers (OR-Tools, the CLIP-MRTA MILP) make plans
that the Rust simulator scores (`mrta replay`), so every number comes from the same rules and
every schedule is validated. Finished (cell, method) results are cached, and a solver's plans
are appended per instance, so a rerun resumes where the last one stopped. The full suite's cache
is results/ (committed: the instances are regenerated from their seed, everything else is kept, so
a fresh clone rewrites the report or resumes the suite without solving again). Then the tables, the
paired t-tests and the box plots are written (docs/RESULTS.md and docs/figures/, or under the
output folder with --quick or --out).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
SEED = 2026
HEURISTICS = ["random", "edf", "nearest", "bigmrta"]


@dataclass(frozen=True)
class Cell:
    name: str
    preset: str  # basic | payload
    map: str  # a benchmark map's file stem
    robots: int
    tasks: int = 100
    # keep only instances whose scarcest specific robot type has exactly this many robots
    scarcest: int | None = None

    @property
    def reference(self) -> str:
        """The E2AN model the t-tests compare against."""
        return "e2an-payload" if self.preset == "payload" else "e2an-basic"


@dataclass(frozen=True)
class Experiment:
    key: str
    title: str
    about: str
    cells: list[Cell]
    solvers: list[str] = field(default_factory=list)  # "ortools", "milp"


MAZE, COMPLEX = "maze-128-128-10", "maze-128-128-2"
EXPERIMENTS = [
    Experiment("0", "Small instances, against the exact MILP",
               "The CLIP-MRTA MILP only finishes on small instances, so it is compared here.",
               [Cell("small3-maze", "basic", MAZE, 3, 15), Cell("small4-maze", "basic", MAZE, 4, 20)],
               ["milp", "ortools"]),
    Experiment("1", "In distribution: basic 7/100 on the benchmark maze",
               "The paper's training setting.", [Cell("basic-maze", "basic", MAZE, 7)], ["milp", "ortools"]),
    Experiment("2", "Generalisation to unseen maps: basic 7/100",
               "Learned methods and heuristics on the maps no model was trained on.",
               [Cell(f"basic-{m}", "basic", m, 7) for m in
                [COMPLEX, "maze-32-32-4", "room-64-64-16", "room-64-64-8", "Berlin_1_256", "random-64-64-20"]]),
    Experiment("3", "Scalability on the benchmark maze",
               "Fleets and task sets smaller and larger than the training setting.",
               [Cell("scale4-50", "basic", MAZE, 4, 50), Cell("scale10-150", "basic", MAZE, 10, 150),
                Cell("scale14-200", "basic", MAZE, 14, 200)], ["ortools"]),
    Experiment("4", "Diverse payloads",
               "The payload preset: 15/100 on the wild map den520d, two other wild maps, and other sizes.",
               [Cell("payload15-den520d", "payload", "den520d", 15),
                Cell("payload15-den001d", "payload", "den001d", 15),
                Cell("payload15-lak202d", "payload", "lak202d", 15),
                Cell("payload8-50", "payload", "den520d", 8, 50),
                Cell("payload30-200", "payload", "den520d", 30, 200)], ["ortools"]),
    Experiment("6", "Hard regimes, where policies differ",
               "Fewer robots than the paper's setting, and the payload preset with its scarcest "
               "robot type at 2 robots.",
               [Cell("hard5-maze", "basic", MAZE, 5), Cell("hard4-maze", "basic", MAZE, 4),
                Cell("hard5-complex", "basic", COMPLEX, 5), Cell("hard4-complex", "basic", COMPLEX, 4),
                Cell("payload15-scarce2", "payload", "den520d", 15, scarcest=2)], ["ortools"]),
]
# Experiment 7: per-decision latency and memory of every policy at these (robots, tasks).
SCALES = [(4, 50), (7, 100), (10, 150), (14, 200)]
# Stand-ins from maps/ when the benchmark maps are absent (--quick only: a smoke run).
STAND_INS = {MAZE: "maze-100-c10", COMPLEX: "maze-100-c10", "maze-32-32-4": "maze-100-c10",
             "room-64-64-16": "rooms-100-r8", "room-64-64-8": "rooms-100-r8",
             "Berlin_1_256": "warehouse-100-s10", "random-64-64-20": "warehouse-100-s10",
             "den520d": "rooms-100-r8", "den001d": "rooms-100-r8", "lak202d": "warehouse-100-s10"}


@dataclass
class Settings:
    out: Path
    quick: bool
    mrta: Path
    maps: Path | None  # None: stand-ins
    count: int
    budgets: list[float]  # OR-Tools seconds per instance
    milp_s: float
    milp_rows: int = 400_000
    skip_slow: bool = False  # leave out OR-Tools budgets over 1 s and the MILP where it is built
    jobs: int = 1  # solver instances at a time

    def slow(self, cell: Cell, method: str) -> bool:
        if method.startswith("ortools"):
            return method_seconds(method) > 1.0
        if method.startswith("milp"):  # where it is too big to build, it only reports so
            from . import milp
            from .problem import Problem

            first = min(instances(cell, self).glob("*.json"))
            return milp.size(Problem.load(first)) <= self.milp_rows
        return False

    def map_file(self, stem: str) -> Path:
        if self.maps is None:
            return REPO / "maps" / f"{STAND_INS[stem]}.map"
        return self.maps / f"{stem}.map"


def head_commit() -> str:
    return run(["git", "-C", REPO, "rev-parse", "--short", "HEAD"]).strip()


def run(cmd: list, **kw) -> str:
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    if out.returncode != 0:
        raise SystemExit(f"error: {' '.join(map(str, cmd))}\n{out.stderr.strip()}")
    return out.stdout


def budget_label(s: float) -> str:
    return f"ortools-{s:g}s"


def method_seconds(method: str) -> float | None:
    """A solver's time budget from its label ("ortools-10s" -> 10.0), None for a policy."""
    name, _, budget = method.rpartition("-")
    if name in ("ortools", "milp") and budget.endswith("s"):
        return float(budget[:-1])
    return None


def models_for(preset: str) -> list[str]:
    """Every model in models/ whose card has the preset's payload types."""
    want = 6 if preset == "payload" else 1
    names = []
    for card in sorted((REPO / "models").glob("*.json")):
        meta = json.loads(card.read_text())
        if meta.get("payload_types", 1) == want and (REPO / "models" / f"{card.stem}.onnx").exists():
            names.append(card.stem)
    return names


def scarcest(instance: dict) -> int:
    """Robots of the scarcest specific payload type (types 2.. of the payload preset)."""
    counts = np.zeros(len(instance["robots"][0]["capacity"]) - 2, dtype=int)
    for r in instance["robots"]:
        for k, c in enumerate(r["capacity"][2:]):
            counts[k] += c > 0
    return int(counts.min())


def instances(cell: Cell, s: Settings) -> Path:
    """The cell's instance folder, written once."""
    folder = s.out / "cells" / cell.name / "instances"
    if folder.is_dir() and any(folder.glob("*.json")):
        return folder
    tmp = folder.with_name("instances.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    count = s.count * (8 if cell.scarcest else 1)
    run([s.mrta, "scenario", "gen", "--preset", cell.preset, "--map", s.map_file(cell.map), "--fit", "100x100",
         "--robots", cell.robots, "--tasks", cell.tasks, "--count", count, "--seed", SEED, "--with-distances",
         "--out", tmp])
    if cell.scarcest:
        kept = [f for f in sorted(tmp.glob("*.json")) if scarcest(json.loads(f.read_text())) == cell.scarcest]
        for f in sorted(tmp.glob("*.json")):
            if f not in kept[: s.count]:
                f.unlink()
    shutil.rmtree(folder, ignore_errors=True)
    tmp.rename(folder)
    return folder


def read_rows(csv: Path) -> list[dict]:
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    return [dict(zip(head, line.split(","))) for line in lines[1:]]


def result_from(summary: str, csv: Path, **extra) -> dict:
    rows = read_rows(csv)
    return dict(summary=json.loads(summary), instances=[r["instance"] for r in rows],
                success_rate=[float(r["success_rate"]) for r in rows], ms=[float(r["ms"]) for r in rows], **extra)


def rust_method(cell: Cell, method: str, folder: Path, s: Settings) -> dict:
    csv = folder.parent / f"{method}.csv"
    policy = ["--policy", method] if method in HEURISTICS else \
        ["--policy", "e2an", "--model", REPO / "models" / f"{method}.onnx"]
    summary = run([s.mrta, "eval", *policy, folder, "--csv", csv, "--seed", SEED])
    return result_from(summary, csv)


def solve_one(method: str, path: Path, milp_s: float, milp_rows: int) -> str:
    """One instance's plan line (run in a worker process)."""
    from . import milp, routing
    from .problem import Problem, plan_line

    p = Problem.load(path)
    if method.startswith("ortools"):
        sol = routing.solve(p, method_seconds(method))
        info = dict(on_time=sol.on_time, status=sol.status, wall_s=sol.wall_s, rss_mb=peak_rss_mb())
    else:
        rows = milp.size(p)
        if rows > milp_rows:
            return plan_line(p, {}, on_time=None, status=f"not built: {rows:,} rows", wall_s=0.0, rows=rows)
        sol = milp.solve(p, milp_s)
        info = dict(on_time=sol.on_time, bound=sol.bound, gap=sol.gap, status=sol.status, wall_s=sol.wall_s,
                    rows=sol.rows, rss_mb=peak_rss_mb())
    return plan_line(p, sol.plans, **info)


def peak_rss_mb() -> float:
    """This worker's peak memory so far (a worker solves the instances of one cell)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def solver_method(cell: Cell, method: str, folder: Path, s: Settings, progress) -> dict:
    """Plans for every instance (appended as they are made, so an interrupted cell resumes; `s.jobs`
    instances at a time, one solver thread each), then scored by `mrta replay`."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    plans = folder.parent / f"{method}.plans.jsonl"
    done = {json.loads(line)["instance"]: json.loads(line) for line in plans.read_text().splitlines()} \
        if plans.exists() else {}
    files = sorted(folder.glob("*.json"))
    todo = [f for f in files if f.name not in done]
    with plans.open("a") as out, ProcessPoolExecutor(max_workers=s.jobs) as pool:
        futures = {pool.submit(solve_one, method, f, s.milp_s, s.milp_rows): f for f in todo}
        for n, fut in enumerate(as_completed(futures)):
            line = fut.result()
            done[futures[fut].name] = json.loads(line)
            out.write(line + "\n")
            out.flush()
            progress(f"{cell.name} {method} {n + 1}/{len(todo)}")
    if any(d["solver"]["on_time"] is None for d in done.values()):
        return dict(skipped=next(d["solver"]["status"] for d in done.values() if d["solver"]["on_time"] is None))
    csv = folder.parent / f"{method}.csv"
    summary = run([s.mrta, "replay", folder, plans, "--label", method, "--csv", csv])
    solver = [done[f.name]["solver"] for f in files]
    res = result_from(summary, csv, solver_wall_s=[x["wall_s"] for x in solver],
                      status=[x["status"] for x in solver], rss_mb=[x.get("rss_mb") for x in solver])
    if method.startswith("milp"):
        res["gap"] = [x["gap"] for x in solver]
    return res


def methods_for(exp: Experiment, cell: Cell, s: Settings) -> list[str]:
    out = HEURISTICS + models_for(cell.preset)
    if "milp" in exp.solvers:
        out.append(f"milp-{s.milp_s:g}s")
    if "ortools" in exp.solvers:
        out += [budget_label(b) for b in s.budgets]
    return out


def evaluate(exps: list[Experiment], s: Settings) -> None:
    from tqdm import tqdm

    jobs = [(e, c, m) for e in exps for c in e.cells for m in methods_for(e, c, s)
            if not (s.skip_slow and s.slow(c, m))]
    # a live bar on a terminal; in a log (CI), one line per finished job instead
    tty = sys.stderr.isatty()
    commit = head_commit()
    bar = tqdm(jobs, desc="cells x methods", unit="job", file=sys.stderr, mininterval=1.0, disable=not tty)
    for n, (exp, cell, method) in enumerate(bar):
        cached = s.out / "cells" / cell.name / f"{method}.json"
        if cached.exists():
            continue
        bar.set_postfix_str(f"{cell.name} {method}")
        if not tty:
            print(f"[{n + 1}/{len(jobs)}] {cell.name} {method}", file=sys.stderr, flush=True)
        folder = instances(cell, s)
        if method_seconds(method) is None:  # a policy
            res = rust_method(cell, method, folder, s)
        else:
            res = solver_method(cell, method, folder, s, lambda what: bar.set_postfix_str(what))
        res["commit"] = commit
        tmp = cached.with_suffix(".tmp")
        tmp.write_text(json.dumps(res))
        tmp.rename(cached)


def computation(s: Settings) -> None:
    """`mrta bench decision` for every basic policy at every scale (cached)."""
    folder = s.out / "computation"
    folder.mkdir(parents=True, exist_ok=True)
    for robots, tasks in SCALES:
        for m in HEURISTICS + models_for("basic"):
            out = folder / f"{m}-{robots}x{tasks}.json"
            if out.exists():
                continue
            print(f"[computation] {m} {robots}/{tasks}", file=sys.stderr, flush=True)
            policy = ["--policy", m] if m in HEURISTICS else \
                ["--policy", "e2an", "--model", REPO / "models" / f"{m}.onnx"]
            text = run([s.mrta, "bench", "decision", *policy, "--robots", robots, "--tasks", tasks,
                        "--map", s.map_file(MAZE), "--episodes", 1 if s.quick else 3, "--json"])
            out.write_text(text)


# The cells of the benchmark maze at the computation scales, for the solvers' rows.
SCALE_CELLS = {(4, 50): "scale4-50", (7, 100): "basic-maze", (10, 150): "scale10-150", (14, 200): "scale14-200"}


def computation_table(s: Settings, data: dict[str, dict[str, dict]]) -> list[str]:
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


# ---------------------------------------------------------------- report


def load(cell: Cell, s: Settings) -> dict[str, dict]:
    folder = s.out / "cells" / cell.name
    return {f.stem: json.loads(f.read_text()) for f in sorted(folder.glob("*.json"))} if folder.is_dir() else {}


def paired_p(a: list[float], b: list[float]) -> float | None:
    """Two-sided paired t-test p-value; 1.0 when the two never differ."""
    import warnings

    from scipy import stats

    d = np.asarray(a) - np.asarray(b)
    if len(d) < 2:
        return None
    if np.allclose(d, 0):
        return 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # near-identical samples
        return float(stats.ttest_rel(a, b).pvalue)


def order(methods: list[str]) -> list[str]:
    """Heuristics first, then by name, a solver's budgets in increasing order (1 s before 10 s)."""
    def key(m: str):
        seconds = method_seconds(m)
        return (m, 0.0) if seconds is None else (m.rpartition("-")[0], seconds)

    return [m for m in HEURISTICS if m in methods] + sorted((m for m in methods if m not in HEURISTICS), key=key)


def cell_table(cell: Cell, results: dict[str, dict], expected: list[str]) -> list[str]:
    ref = results.get(cell.reference)
    lines = ["| method | median | IQR | mean | min | p vs " + cell.reference + " | wall per instance |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for m in order(list(results)):
        r = results[m]
        if "skipped" in r:
            lines.append(f"| {m} | not run: {r['skipped']} | | | | | |")
            continue
        x = np.asarray(r["success_rate"])
        q1, med, q3 = np.quantile(x, [0.25, 0.5, 0.75])
        if ref is None or m == cell.reference:
            p = "" if m == cell.reference else "n/a"
        else:
            pv = paired_p(ref["success_rate"], r["success_rate"])
            p = "n/a" if pv is None else (f"**{pv:.2g}**" if pv < 0.05 else f"{pv:.2g}")
        wall = np.mean(r.get("solver_wall_s") or np.asarray(r["ms"]) / 1e3)
        name = f"**{m}**" if m == cell.reference else m
        extra = ""
        if "gap" in r:
            extra = f" (gap mean {np.mean(r['gap']):.3f})"
        lines.append(f"| {name}{extra} | {med:.3f} | {q1:.3f}-{q3:.3f} | {x.mean():.4f} | {x.min():.3f} | {p} | "
                     f"{wall:.3g} s |")
    for m in expected:
        if m not in results:
            lines.append(f"| {m} | pending: not run yet | | | | | |")
    return lines


def box_plot(exp: Experiment, data: dict[str, dict[str, dict]], path: Path) -> None:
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
        box = ax.boxplot([results[m]["success_rate"] for m in names], patch_artist=True)
        for patch, m in zip(box["boxes"], names):
            patch.set_facecolor("#d95f02" if m == cell.reference else "#7570b3" if m not in HEURISTICS else "#bbbbbb")
        ax.set_xticks(range(1, len(names) + 1), names, rotation=60, ha="right", fontsize=7)
        ax.set_title(f"{cell.name} ({cell.robots}/{cell.tasks})", fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    fig.suptitle(f"Experiment {exp.key}: {exp.title}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ablation_table(exps: list[Experiment], data: dict[str, dict[str, dict]]) -> list[str]:
    """E2AN against FFE and FFD trained on the same preset (e2an-basic vs ffe-basic, ...)."""
    lines = ["| cell | E2AN | FFE | FFD | p (E2AN vs FFE) | p (E2AN vs FFD) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for exp in exps:
        for cell in exp.cells:
            r = data.get(cell.name, {})
            ref = cell.reference
            if ref not in r:
                continue
            ffe, ffd = f"ffe-{cell.preset}", f"ffd-{cell.preset}"
            mean = lambda m: f"{np.mean(r[m]['success_rate']):.4f}" if m in r else "n/a"
            p = lambda m: "n/a" if m not in r else f"{paired_p(r[ref]['success_rate'], r[m]['success_rate']):.2g}"
            lines.append(f"| {cell.name} ({cell.preset}) | {mean(ref)} | {mean(ffe)} | {mean(ffd)} | "
                         f"{p(ffe)} | {p(ffd)} |")
    return lines


def report(exps: list[Experiment], s: Settings, md: Path, figures: Path) -> None:
    data = {c.name: load(c, s) for e in EXPERIMENTS for c in e.cells}
    # a cache fills over several runs (and sessions): say which commits its results came from
    made = sorted({r["commit"] for cell in data.values() for r in cell.values() if r.get("commit")})
    rel = os.path.relpath(figures, md.parent)
    out = ["# Results", "",
           f"Produced by `mrta-eval{' --quick' if s.quick else ''}` (`make eval`) at commit `{head_commit()}` "
           + (f"from results computed at {', '.join(f'`{c}`' for c in made)} " if made else "")
           + "(each result records its commit) on the 2-core development machine. Every cell is a folder of "
           "instances written by `mrta scenario gen "
           f"--preset P --map MAP --fit 100x100 --robots R --tasks T --count {s.count} --seed {SEED} "
           "--with-distances`; heuristics and models run in the Rust simulator (`mrta eval`, models through "
           "ONNX Runtime on the CPU, greedy); the reference solvers' plans are scored by the same simulator "
           "(`mrta replay`: each robot does its plan, tasks a plan leaves out are appended afterwards by "
           "earliest deadline to the robot free first), and every schedule is re-validated.", "",
           "Success rate = tasks finished by their deadline / all tasks, per instance. p = two-sided paired "
           "t-test over the cell's instances of the reference E2AN model against each method (bold when < "
           "0.05; 1 when the two never differ). Wall = time per instance (the solver's own time for OR-Tools "
           "and the MILP; the whole episode for policies).", "",
           "Reference solvers, one thread each: OR-Tools routing as a prize-collecting VRP (one disjunction "
           "per task with the same penalty, hard deadlines on a finish-time dimension, per-robot transit "
           "matrices of travel plus that robot's service time; parallel cheapest insertion, then guided "
           "local search for the whole budget); the CLIP-MRTA MILP on HiGHS under a time limit, scored by "
           "its best incumbent, with gap = (dual bound - incumbent) / bound in tasks, built only where it "
           f"has at most {s.milp_rows:,} rows.", ""]
    if s.maps is None:
        out += ["**Smoke run: the benchmark maps were absent, so bundled maps stood in for them. These "
                "figures say nothing about the paper's maps.**", ""]
    for exp in exps:
        out += [f"## Experiment {exp.key}: {exp.title}", "", exp.about, ""]
        for cell in exp.cells:
            if not data.get(cell.name):
                continue
            out += [f"### {cell.name}: {cell.preset} {cell.robots}/{cell.tasks} on {cell.map}"
                    + (f" (scarcest type at {cell.scarcest} robots)" if cell.scarcest else ""), ""]
            out += cell_table(cell, data[cell.name], methods_for(exp, cell, s)) + [""]
        fig = figures / f"experiment-{exp.key}.png"
        box_plot(exp, data, fig)
        if fig.exists():
            out += [f"![Experiment {exp.key}]({rel}/{fig.name})", ""]
    out += ["## Experiment 5: ablations (E2AN vs FFE vs FFD)", "",
            "Mean success rate of E2AN and its ablations on every cell above, each trained on the cell's "
            "preset with the same recipe and budget (basic: e2an-basic, ffe-basic, ffd-basic; payload: "
            "e2an-payload, ffe-payload, ffd-payload), with paired t-tests.", ""] + ablation_table(exps, data) + [""]
    out += ["## Experiment 7: computation", "",
            "Per-decision latency (p50 / p99 over whole episodes, one thread, features + model + mask) "
            "and the process's peak memory, from `mrta bench decision` on the benchmark maze (timed "
            "while the rest of the suite ran, so read them as upper bounds; quiet-machine figures are in "
            "[BENCHMARKS.md](BENCHMARKS.md)). The solvers plan whole instances: their rows are the mean wall "
            "time per instance and the solver process's peak memory.", ""] + computation_table(s, data) + [""]
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text("\n".join(out))
    print(f"wrote {md} and {figures}/", file=sys.stderr)


def settings(args) -> Settings:
    mrta = Path(os.environ.get("MRTA_BIN", REPO / "target" / "release" / "mrta"))
    if not mrta.exists():
        raise SystemExit(f"error: {mrta} is missing: run `cargo build --release` (or set MRTA_BIN)")
    maps = Path(os.environ.get("MRTA_BENCH_MAPS", REPO.parent / "shared" / "maps"))
    if not maps.is_dir():
        if not args.quick:
            raise SystemExit(f"error: the benchmark maps are not at {maps}: set MRTA_BENCH_MAPS "
                             "(or run --quick, which stands bundled maps in for them)")
        print(f"warning: no benchmark maps at {maps}; bundled maps stand in (smoke run)", file=sys.stderr)
        maps = None
    if args.quick:
        return Settings(args.out or REPO / "target" / "eval-quick", True, mrta, maps, 3, args.budgets or [0.2, 1.0],
                        5.0)
    # 10 s rather than 30 s as the long budget: 16 cells x 100 instances x 30 s is 13 hours of one
    # core, and on a sample of hard cells 10 s already gets most of what 30 s adds over 1 s
    return Settings(args.out or REPO / "results", False, mrta, maps, 100, args.budgets or [1.0, 10.0],
                    60.0)


def budgets(text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: want seconds separated by commas, like 1,10") from None
    if not out or any(not (x > 0) for x in out):
        raise argparse.ArgumentTypeError(f"{text!r}: every budget must be more than 0 seconds")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="mrta-eval", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Experiments: " + "; ".join(f"{e.key}: {e.title}" for e in EXPERIMENTS)
                                 + ". Experiment 5 (ablations) and 7 (computation) are tables over the others.")
    ap.add_argument("--quick", action="store_true",
                    help="3 instances per cell, OR-Tools at 0.2 s and 1 s, the MILP at 5 s: a run of minutes "
                         "(results under the output folder, docs/ untouched)")
    ap.add_argument("--only", help="comma-separated experiment keys (default: all)")
    ap.add_argument("--out", type=Path, help="cache folder (default results/, or target/eval-quick); with "
                    "--out the report is written there too, not to docs/")
    ap.add_argument("--report-only", action="store_true", help="write the report from what is cached")
    ap.add_argument("--skip-slow", action="store_true",
                    help="leave out OR-Tools budgets over 1 s and the MILP where it is built (hours); the report marks "
                         "them pending")
    ap.add_argument("--budgets", type=budgets, metavar="S,S",
                    help="OR-Tools time budgets in seconds per instance (default 1,10; --quick 0.2,1)")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="solver instances at a time, one process and one thread each (default 1; the "
                         "budgets are wall-clock, so keep N at most the idle cores)")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        raise SystemExit(f"error: --jobs {args.jobs}: need at least 1")
    s = settings(args)
    s.skip_slow, s.jobs = args.skip_slow, args.jobs
    keys = args.only.split(",") if args.only else [e.key for e in EXPERIMENTS]
    unknown = [k for k in keys if k not in {e.key for e in EXPERIMENTS} | {"7"}]
    if unknown:
        raise SystemExit(f"error: --only {','.join(unknown)}: no such experiment "
                         f"(have {', '.join(e.key for e in EXPERIMENTS)})")
    exps = [e for e in EXPERIMENTS if e.key in keys]
    if not args.report_only:
        evaluate(exps, s)
        if not args.only or "7" in keys:
            computation(s)
    # docs/ holds the full suite's report from the default cache; any other run reports beside its cache
    md, figures = (s.out / "RESULTS.md", s.out / "figures") if s.quick or args.out else \
        (REPO / "docs" / "RESULTS.md", REPO / "docs" / "figures")
    report([e for e in EXPERIMENTS if any(load(c, s) for c in e.cells)], s, md, figures)


if __name__ == "__main__":
    main()
