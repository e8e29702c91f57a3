"""VROOM on the shared formulation (`formulation`), at its default exploration level.

Locations are the formulation's nodes. Robot r is a vehicle with its own profile (the
formulation's transit matrix as its durations), starting at its cell with no end (an open
route). A task is a job whose time window closes at its deadline: with service folded into the
arcs, arriving is finishing. VROOM leaves a job unassigned when it cannot fit, and ranks
solutions by the priorities assigned, then the jobs assigned, then cost, so a task's priority is
its weight (VROOM takes 0-100; every cell here uses at most 5). Who may take a task is a skill:
job b needs skill b, which only the robots allowed and equipped for it have.
"""

from __future__ import annotations

from .formulation import Solution, formulate
from .problem import Problem

EXPLORATION = 5  # VROOM's default (`vroom -x`), its most thorough


def solve(problem: Problem, exploration: int = EXPLORATION) -> Solution:
    import vroom

    f = formulate(problem)
    if not f.k:
        return f.empty("nothing schedulable")
    inp = vroom.Input()
    for r, m in enumerate(f.transit):
        inp.set_durations_matrix(f"r{r}", m.tolist())
    for r in range(f.robots):
        skills = {b for b in range(f.k) if f.ok[r, b]}
        inp.add_vehicle(vroom.Vehicle(r, start=f.start(r), profile=f"r{r}", skills=skills))
    weighted = len(set(problem.priority[f.served])) > 1
    for b, t in enumerate(f.served):
        priority = int(problem.priority[t]) if weighted else 0
        window = vroom.TimeWindow(0, int(f.deadline[b]))
        inp.add_job(vroom.Job(b, location=b, skills={b}, priority=priority, time_windows=[window]))
    sol = inp.solve(exploration_level=exploration, nb_threads=1)
    routes: list[list[int]] = [[] for _ in range(f.robots)]
    for step in sol.routes.itertuples():
        if step.type == "job":
            routes[int(step.vehicle_id)].append(int(step.id))
    return f.solution(routes, "solved")
