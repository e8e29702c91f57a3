"""The routing solver a user would reach for: OR-Tools as a prize-collecting vehicle routing
problem with hard deadlines, on the shared formulation (`formulation`: a routing profile per
robot with its service time folded into the arcs, open routes, optional tasks).

One vehicle per robot. One disjunction per task whose penalty is the task's priority (its prize)
times a unit larger than any route's total time, so dropping a task costs its weight and nothing
else competes with it (travel time is only the tie-break); each task may only go to the robots
allowed to take it and equipped for it. That is SetAllowedVehiclesForIndex's restriction, set on
the node's vehicle variable directly: the Python binding of OR-Tools 9.15 takes no list for that
call's absl::Span argument. The time dimension's cumul at a task is its finish time, and the
deadline is that node's upper bound.
"""

from __future__ import annotations

from .formulation import Solution, formulate
from .problem import Problem


def solve(problem: Problem, time_limit_s: float) -> Solution:
    """The best plan found within `time_limit_s` (guided local search runs the whole budget)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    f = formulate(problem)
    if not f.k:
        return f.empty("nothing schedulable")
    manager = pywrapcp.RoutingIndexManager(f.nodes, f.robots, [f.start(r) for r in range(f.robots)], [f.end] * f.robots)
    routing = pywrapcp.RoutingModel(manager)
    # native matrices: OR-Tools calls transits millions of times, a Python callback each time is slow
    callbacks = [routing.RegisterTransitMatrix(m.tolist()) for m in f.transit]
    for r, cb in enumerate(callbacks):
        routing.SetArcCostEvaluatorOfVehicle(cb, r)
    routing.AddDimensionWithVehicleTransits(callbacks, 0, f.horizon, True, "time")
    clock = routing.GetDimensionOrDie("time")
    unit = 1000 * f.horizon * (f.k + 1)  # more than any route's total time
    weight = problem.priority / problem.priority[f.served].min()  # the lightest served task: 1
    for b, t in enumerate(f.served):
        index = manager.NodeToIndex(b)
        # capped so that the penalties of every task together stay within int64
        routing.AddDisjunction([index], min(round(unit * weight[t]), 2**62 // f.k))
        clock.CumulVar(index).SetMax(int(f.deadline[b]))
        # the robots that may take it and are equipped for it, or none (-1: dropped)
        routing.VehicleVar(index).SetValues([-1] + [r for r in range(f.robots) if f.ok[r, b]])

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PARALLEL_CHEAPEST_INSERTION
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    found = routing.SolveWithParameters(params)
    if found is None:
        return f.empty("no solution")
    routes = []
    for r in range(f.robots):
        nodes, index = [], routing.Start(r)
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if node < f.k:
                nodes.append(node)
            index = found.Value(routing.NextVar(index))
        routes.append(nodes)
    return f.solution(routes, "solved")
