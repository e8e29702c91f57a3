"""Running the cells: instances written once per cell, heuristics and models through
`mrta eval`, the reference solvers' plans (in worker processes, appended per instance so an
interrupted cell resumes) scored by `mrta replay`, and each finished (cell, method) cached as
cells/CELL/METHOD.json under the output folder."""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from ..instances import PATTERN, instance_files, read
from ..paths import REPO
from ..presets import BASIC_TYPES, HEURISTICS
from .catalogue import (
    ANYTIME_GUIDES,
    HARD,
    LONG_ANYTIME,
    PLANS,
    SEED,
    SLOW_PLANS,
    STAND_INS,
    VROOM,
    Cell,
    Experiment,
    anytime_label,
    anytime_seconds,
    budget_label,
    is_solver,
    method_seconds,
    models_for,
    policy_args,
    rollouts_for,
)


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
    # leave out solver budgets over 1 s, VROOM, plan-100, and the MILP where it is built
    skip_slow: bool = False
    jobs: int = 1  # solver instances at a time
    anytime: tuple[float, ...] = (0.1, 1.0)  # the anytime solve's budgets in seconds per instance
    methods: set[str] | None = None  # run only these methods (slow ones included); None: every one

    def slow(self, cell: Cell, method: str) -> bool:
        if method == VROOM or method in SLOW_PLANS:  # seconds to minutes per instance, by its size
            return True
        if anytime_seconds(method) is not None:
            return anytime_seconds(method) > 1.0
        if method.startswith(("ortools", "pyvrp")):
            return method_seconds(method) > 1.0
        if method.startswith("milp"):  # where it is too big to build, it only reports so
            from .. import milp
            from ..problem import Problem

            first = instance_files(instances(cell, self))[0]
            return milp.size(Problem.load(first)) <= self.milp_rows
        return False

    def map_file(self, stem: str) -> Path:
        if self.maps is None:
            return REPO / "maps" / f"{STAND_INS[stem]}.map"
        return self.maps / f"{stem}.map"


def run(cmd: list, **kw) -> str:
    """A command's stdout; a failure ends the suite with the command and its stderr."""
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=False, **kw)
    if out.returncode != 0:
        raise SystemExit(f"error: {' '.join(map(str, cmd))}\n{out.stderr.strip()}")
    return out.stdout


def cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo, else what the platform module says)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "an unknown CPU"


def machine() -> str:
    """The machine this run is on (recorded with each result): the cores it may use and the CPU."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"a machine with {cores} core{'' if cores == 1 else 's'} ({cpu_model()})"


def head_commit() -> str:
    return run(["git", "-C", REPO, "rev-parse", "--short", "HEAD"]).strip()


def methods_for(exp: Experiment, cell: Cell, s: Settings) -> list[str]:
    out = [*HEURISTICS, *models_for(cell.preset)]
    if exp.search:
        # on the cells with OR-Tools' long budgets, the anytime solve at 10 s too (VROOM's time)
        long = () if s.quick or not cell.long_budgets else (LONG_ANYTIME,)
        out += [*rollouts_for(cell.preset), *(anytime_label(b) for b in (*s.anytime, *long))]
        if exp.key == HARD and cell.preset == "basic" and 1.0 in s.anytime:
            out += [anytime_label(1.0, g) for g, model in ANYTIME_GUIDES.items() if model in out]
    if exp.plans:
        out += [*PLANS]
    if "milp" in exp.solvers:
        out.append(f"milp-{s.milp_s:g}s")
    if "routing" in exp.solvers:
        long = () if s.quick else cell.long_budgets  # OR-Tools only: the longest budgets cost hours
        out += [budget_label(b) for b in sorted({*s.budgets, *long})]
        out += [*(budget_label(b, "pyvrp") for b in sorted(s.budgets)), VROOM]
    return out


def scarcest(capacity) -> int:
    """Robots of the scarcest specific payload type, from an instance's [R, P] capacities."""
    return int((capacity[:, BASIC_TYPES:] > 0).sum(0).min())


def instances(cell: Cell, s: Settings) -> Path:
    """The cell's instance folder, written once."""
    folder = s.out / "cells" / cell.name / "instances"
    if folder.is_dir() and any(folder.glob(PATTERN)):
        return folder
    tmp = folder.with_name("instances.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    count = s.count * (8 if cell.scarcest else 1)
    run([s.mrta, "scenario", "gen", "--preset", cell.preset, "--map", s.map_file(cell.map), "--fit", "100x100",
         "--robots", cell.robots, "--tasks", cell.tasks, "--count", count, "--seed", SEED, "--with-distances",
         *cell.constraints, "--out", tmp])  # fmt: skip
    if cell.scarcest:
        files = instance_files(tmp)
        kept = [f for f in files if scarcest(read(f).capacity) == cell.scarcest][: s.count]
        for f in files:
            if f not in kept:
                f.unlink()
    shutil.rmtree(folder, ignore_errors=True)
    tmp.rename(folder)
    return folder


def result_from(summary: str, csv: Path, **extra) -> dict:
    """A cached result: `mrta eval`/`mrta replay`'s summary and its per-instance CSV rows."""
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    rows = [dict(zip(head, line.split(","))) for line in lines[1:]]
    return dict(
        summary=json.loads(summary),
        instances=[r["instance"] for r in rows],
        success_rate=[float(r["success_rate"]) for r in rows],
        weighted_success_rate=[float(r["weighted_success_rate"]) for r in rows],
        ms=[float(r["ms"]) for r in rows],
        **extra,
    )


def rust_method(cell: Cell, method: str, folder: Path, s: Settings) -> dict:
    csv = folder.parent / f"{method}.csv"
    summary = run([s.mrta, "eval", *policy_args(method, cell.reference), folder, "--csv", csv, "--seed", SEED])
    return result_from(summary, csv)


def solve_one(method: str, path: Path, milp_s: float, milp_rows: int) -> str:
    """One instance's plan line (run in a worker process)."""
    from .. import milp, pyvrp_solver, routing, vroom_solver
    from ..problem import Problem, plan_line

    p = Problem.load(path)
    if not method.startswith("milp"):
        if method == VROOM:
            sol = vroom_solver.solve(p)
        elif method.startswith("pyvrp"):
            sol = pyvrp_solver.solve(p, method_seconds(method))
        else:
            sol = routing.solve(p, method_seconds(method))
        info = {
            "on_time": sol.on_time,
            "on_time_weight": sol.on_time_weight,
            "status": sol.status,
            "wall_s": sol.wall_s,
            "rss_mb": peak_rss_mb(),
        }
    else:
        rows = milp.size(p)
        if rows > milp_rows:
            return plan_line(p, {}, on_time=None, status=f"not built: {rows:,} rows", wall_s=0.0, rows=rows)
        sol = milp.solve(p, milp_s)
        info = {
            "on_time": sol.on_time,
            "on_time_weight": sol.on_time_weight,
            "bound": sol.bound,
            "gap": sol.gap,
            "status": sol.status,
            "wall_s": sol.wall_s,
            "rows": sol.rows,
            "rss_mb": peak_rss_mb(),
        }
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
    done = {}
    if plans.exists():
        done = {d["instance"]: d for d in map(json.loads, plans.read_text().splitlines())}
    files = instance_files(folder)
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
        return {"skipped": next(d["solver"]["status"] for d in done.values() if d["solver"]["on_time"] is None)}
    csv = folder.parent / f"{method}.csv"
    summary = run([s.mrta, "replay", folder, plans, "--label", method, "--csv", csv])
    solver = [done[f.name]["solver"] for f in files]
    res = result_from(
        summary,
        csv,
        solver_wall_s=[x["wall_s"] for x in solver],
        status=[x["status"] for x in solver],
        rss_mb=[x.get("rss_mb") for x in solver],
    )
    if method.startswith("milp"):
        res["gap"] = [x["gap"] for x in solver]
    return res


def evaluate(exps: list[Experiment], s: Settings) -> None:
    """Every (cell, method) of `exps` not cached yet, each cached as it finishes."""
    from tqdm import tqdm

    def wanted(c: Cell, m: str) -> bool:
        return m in s.methods if s.methods is not None else not (s.skip_slow and s.slow(c, m))

    jobs = [(e, c, m) for e in exps for c in e.cells for m in methods_for(e, c, s) if wanted(c, m)]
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
        if not is_solver(method):  # a policy
            res = rust_method(cell, method, folder, s)
        else:
            res = solver_method(cell, method, folder, s, lambda what: bar.set_postfix_str(what))
        res["commit"] = commit
        res["machine"] = machine()
        tmp = cached.with_suffix(".tmp")
        tmp.write_text(json.dumps(res))
        tmp.rename(cached)


def load(cell: Cell, s: Settings) -> dict[str, dict]:
    """The cell's cached results by method."""
    folder = s.out / "cells" / cell.name
    return {f.stem: json.loads(f.read_text()) for f in sorted(folder.glob("*.json"))} if folder.is_dir() else {}
