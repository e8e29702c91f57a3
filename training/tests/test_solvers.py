"""The reference solvers: the MILP and the routing solvers (OR-Tools, PyVRP, VROOM) against an
exhaustive search on tiny instances, and their plans scored by the Rust simulator (`mrta replay`)."""

import itertools
import json

import numpy as np
import pytest

from mrta_train import milp, pyvrp_solver, routing, vroom_solver
from mrta_train.instances import instance_files
from mrta_train.problem import Problem, plan_line

from .conftest import REPO


@pytest.fixture(scope="module")
def tiny(run, tmp_path_factory):
    """Instances of 2 robots and 6 tasks on the bundled maze fitted to 30x30, with distances."""
    root = tmp_path_factory.mktemp("tiny")
    run("scenario", "gen", "--preset", "basic", "--map", REPO / "maps" / "maze-100-c10.map", "--fit", "30x30",
        "--robots", "2", "--tasks", "6", "--count", "5", "--seed", "11", "--with-distances", "--out", root)  # fmt: skip
    return root


@pytest.fixture(scope="module")
def tiny_constrained(run, tmp_path_factory):
    """The same instances with half the tasks pinned to one robot and priorities 1, 2 or 5."""
    root = tmp_path_factory.mktemp("tiny-constrained")
    run("scenario", "gen", "--preset", "basic", "--map", REPO / "maps" / "maze-100-c10.map", "--fit", "30x30",
        "--robots", "2", "--tasks", "6", "--count", "5", "--seed", "11", "--with-distances", "--out", root,
        "--allowed-share", "0.5", "--allowed-max", "1", "--priorities", "1,2,5")  # fmt: skip
    return root


def best_possible(p: Problem) -> float:
    """The most priority done on time (the most tasks when every priority is 1), by trying every
    sequence per robot and every disjoint pair."""
    svc = p.service()
    ok = p.compatible()
    n_robots, n_tasks = p.shape
    feasible = []  # per robot: frozensets of tasks some order finishes all on time
    for r in range(n_robots):
        sets = {frozenset()}
        for k in range(1, n_tasks + 1):
            for seq in itertools.permutations([t for t in range(n_tasks) if ok[r, t]], k):
                time, prev, good = 0.0, None, True
                for t in seq:
                    d = p.robot_task[r, t] if prev is None else p.task_task[prev, t]
                    time += d / p.speed + svc[r, t]
                    if time > p.deadline[t]:
                        good = False
                        break
                    prev = t
                if good:
                    sets.add(frozenset(seq))
        feasible.append(sets)
    assert n_robots == 2

    def weight(tasks: frozenset) -> float:
        return sum(p.priority[t] for t in tasks)

    return max(weight(a) + weight(b) for a in feasible[0] for b in feasible[1] if not a & b)


def tight(p: Problem) -> Problem:
    """Deadlines cut to 20%, so not every task fits and the optimum is interesting."""
    p.deadline = p.deadline * 0.2
    return p


def test_the_milp_finds_the_optimum_and_proves_it(tiny):
    for f in instance_files(tiny):
        p = tight(Problem.load(f))
        s = milp.solve(p, time_limit_s=30)
        assert s.status == "Optimal", (f.name, s.status)
        assert s.on_time == best_possible(p), f.name
        assert s.gap == pytest.approx(0.0, abs=1e-6)
        assert s.on_time == pytest.approx(s.bound, abs=1e-6)


# the routing solvers on the shared formulation, each at a budget that is plenty for 6 tasks
ROUTING = {
    "ortools": lambda p: routing.solve(p, time_limit_s=1.0),
    "pyvrp": lambda p: pyvrp_solver.solve(p, time_limit_s=0.5),
    "vroom": vroom_solver.solve,
}


@pytest.mark.parametrize("solver", ROUTING)
def test_a_routing_solver_never_beats_the_optimum_and_reaches_it_here(tiny, solver):
    for f in instance_files(tiny):
        p = tight(Problem.load(f))
        s = ROUTING[solver](p)
        assert s.on_time == best_possible(p), f.name
        assert s.status == "solved"


@pytest.mark.parametrize("solver", ["milp", *ROUTING])
def test_every_solver_honours_robots_lists_and_maximises_the_priority_done(tiny_constrained, solver):
    pinned = 0
    for f in instance_files(tiny_constrained):
        p = tight(Problem.load(f))
        pinned += int((~p.allowed).any(0).sum())
        best = best_possible(p)
        s = milp.solve(p, time_limit_s=30) if solver == "milp" else ROUTING[solver](p)
        assert s.on_time_weight == pytest.approx(best), f.name
        for r, robot in enumerate(p.robots):
            for t in s.plans[robot]:
                assert p.allowed[r, p.tasks.index(t)], (f.name, robot, t)
    assert pinned >= 5, pinned


@pytest.mark.parametrize("solver", ROUTING)
def test_plans_are_scored_by_the_simulator(tiny, run, tmp_path, solver):
    files = instance_files(tiny)
    lines, claimed = [], []
    for f in files:
        p = Problem.load(f)
        s = ROUTING[solver](p)
        lines.append(plan_line(p, s.plans, on_time=s.on_time))
        claimed.append(s.on_time)
    plans = tmp_path / "plans.jsonl"
    plans.write_text("\n".join(lines) + "\n")
    csv = tmp_path / "rows.csv"
    summary = json.loads(run("replay", tiny, plans, "--label", solver, "--csv", csv))
    assert summary["policy"] == solver and summary["instances"] == len(files)
    rows = [line.split(",") for line in csv.read_text().splitlines()[1:]]
    success = [int(r[2]) for r in rows]
    # the simulator may do dropped tasks afterwards; it never loses one the plan does on time
    assert all(s >= c for s, c in zip(success, claimed)), (success, claimed)


def test_a_bad_plan_is_refused_with_the_instance_named(tiny, mrta_bin, tmp_path):
    import subprocess

    f = instance_files(tiny)[0]
    p = Problem.load(f)
    bad = tmp_path / "bad.jsonl"
    bad.write_text(plan_line(p, {p.robots[0]: [p.tasks[0], p.tasks[0]]}) + "\n")
    out = subprocess.run([str(mrta_bin), "replay", str(tiny), str(bad)], capture_output=True, text=True, check=False)
    assert out.returncode == 2
    assert "no plan for" in out.stderr or "not pending" in out.stderr, out.stderr


def test_slot_bound_is_never_below_what_an_on_time_sequence_needs(tiny):
    p = tight(Problem.load(instance_files(tiny)[0]))
    s = milp.solve(p, time_limit_s=30)
    per_robot = np.array([len(s.plans[r]) for r in p.robots])
    assert (per_robot <= milp.slots(p)).all()
