"""PyVRP (iterated local search) on the shared formulation (`formulation`).

Locations are the formulation's nodes: the robots' starts and the shared end are depots, the
offered tasks clients with a prize and `required=False`. Robot r is a vehicle type of one vehicle
with its own profile (the formulation's transit matrix as both distance and duration), starting
at its cell and ending at the free end. A client's latest start is its deadline: with service
folded into the arcs, arriving is finishing. Arcs a robot may not take cost more than any
deadline, so a route using one has time warp and is not feasible. The prize per unit of priority
is more than all routes' travel together, so no travel saving is worth a task.
"""

from __future__ import annotations

import numpy as np

from .formulation import Solution, formulate
from .problem import Problem

SEED = 2026  # PyVRP's search is randomised; a fixed seed makes a plan reproducible at a budget


def solve(problem: Problem, time_limit_s: float) -> Solution:
    import pyvrp
    from pyvrp.stop import MaxRuntime

    f = formulate(problem)
    if not f.k:
        return f.empty("nothing schedulable")
    # locations in PyVRP's order: depots (the starts, then the end) before clients (the tasks)
    order = [*range(f.k, f.nodes), *range(f.k)]
    locations = [pyvrp.Location(0, 0) for _ in order]  # no coordinates: the matrices are the metric
    depots = [pyvrp.Depot(i) for i in range(f.robots + 1)]
    unit = f.horizon * (f.robots + 1)  # more than every route's travel together
    weight = problem.priority[f.served] / problem.priority[f.served].min()
    clients = [
        pyvrp.Client(f.robots + 1 + b, tw_late=int(f.deadline[b]), prize=round(unit * weight[b]), required=False)
        for b in range(f.k)
    ]
    vehicles = [
        pyvrp.VehicleType(1, start_depot=r, end_depot=f.robots, profile=r, unit_distance_cost=1)
        for r in range(f.robots)
    ]
    matrices = [np.ascontiguousarray(m[np.ix_(order, order)]) for m in f.transit]
    for m in matrices:
        np.fill_diagonal(m, 0)  # PyVRP's rule; a stop is never its own successor
    data = pyvrp.ProblemData(locations, clients, depots, vehicles, matrices, matrices)
    result = pyvrp.solve(data, stop=MaxRuntime(time_limit_s), seed=SEED, collect_stats=False)
    if not result.best.is_feasible():
        return f.empty("no feasible solution")
    routes: list[list[int]] = [[] for _ in range(f.robots)]
    for route in result.best.routes():
        routes[route.vehicle_type()] = [a.idx for a in route if a.is_client()]
    return f.solution(routes, "solved")
