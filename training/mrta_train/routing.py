"""The routing solver a user would reach for: OR-Tools as a prize-collecting vehicle routing
problem with hard deadlines.

One vehicle per robot, starting at its cell, with open routes (a shared dummy end). One
disjunction per task whose penalty is the task's priority (its prize) times a unit larger than
any route's total time, so dropping a task costs its weight and nothing else competes with it
(travel time is only the tie-break); each task may only go to the robots allowed to take it and
equipped for it. That is SetAllowedVehiclesForIndex's restriction, set on the node's vehicle
variable directly: the Python binding of OR-Tools 9.15 takes no list for that call's
absl::Span argument. A per-vehicle transit callback
charges travel plus the *destination's* service time for that robot, so the time dimension's
cumul at a task is its finish time, and the deadline is that node's upper bound. Times are in
integer milli-units rounded up, so a plan that meets a rounded deadline meets the real one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .problem import Problem

SCALE = 1000  # time units -> integer milli-units


@dataclass
class Solution:
    plans: dict[str, list[str]]
    on_time: int  # tasks the solver schedules by their deadline
    on_time_weight: float  # their priorities summed
    status: str
    wall_s: float


def solve(problem: Problem, time_limit_s: float) -> Solution:
    """The best plan found within `time_limit_s` (guided local search runs the whole budget)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    started = time.perf_counter()
    n_robots, n_tasks = problem.shape
    svc = problem.service()
    ok = problem.compatible()
    # only tasks some robot can do on time alone can be scheduled on time
    alone = np.where(ok, problem.robot_task / problem.speed + svc, np.inf)
    served = [t for t in range(n_tasks) if (alone[:, t] <= problem.deadline[t]).any()]
    if not served:
        return Solution({r: [] for r in problem.robots}, 0, 0.0, "nothing schedulable", time.perf_counter() - started)
    # nodes: served tasks 0..k-1, robot starts k..k+R-1, the shared end k+R
    k = len(served)
    starts = [k + r for r in range(n_robots)]
    end = k + n_robots
    manager = pywrapcp.RoutingIndexManager(k + n_robots + 1, n_robots, starts, [end] * n_robots)
    routing = pywrapcp.RoutingModel(manager)
    horizon = math.ceil(problem.deadline.max() * SCALE) + 1
    big = 10 * horizon  # a transit no route can take

    def transits(r: int) -> list[list[int]]:
        """Node-to-node transit for robot r: travel plus its service time at the destination task."""
        origin = np.vstack(
            [problem.task_task[np.ix_(served, served)], problem.robot_task[:, served], np.zeros((1, k))]
        )  # rows: tasks, robot starts, the end
        x = np.ceil((origin / problem.speed + svc[r, served]) * SCALE)
        x = np.where(np.isfinite(x), x, big).astype(np.int64)
        m = np.zeros((k + n_robots + 1, k + n_robots + 1), dtype=np.int64)
        m[:, :k] = x  # arriving at a robot start or the end costs nothing
        return m.tolist()

    # native matrices: OR-Tools calls transits millions of times, a Python callback each time is slow
    callbacks = [routing.RegisterTransitMatrix(transits(r)) for r in range(n_robots)]
    for r, cb in enumerate(callbacks):
        routing.SetArcCostEvaluatorOfVehicle(cb, r)
    routing.AddDimensionWithVehicleTransits(callbacks, 0, horizon, True, "time")
    clock = routing.GetDimensionOrDie("time")
    unit = 1000 * horizon * (k + 1)  # more than any route's total time
    weight = problem.priority / problem.priority[served].min()  # the lightest served task: 1
    for b, t in enumerate(served):
        index = manager.NodeToIndex(b)
        # capped so that the penalties of every task together stay within int64
        routing.AddDisjunction([index], min(round(unit * weight[t]), 2**62 // k))
        clock.CumulVar(index).SetMax(math.floor(problem.deadline[t] * SCALE))
        # the robots that may take it and are equipped for it, or none (-1: dropped)
        routing.VehicleVar(index).SetValues([-1] + [r for r in range(n_robots) if ok[r, t]])

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PARALLEL_CHEAPEST_INSERTION
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    found = routing.SolveWithParameters(params)
    plans: dict[str, list[str]] = {r: [] for r in problem.robots}
    if found is None:
        return Solution(plans, 0, 0.0, "no solution", time.perf_counter() - started)
    for r, robot in enumerate(problem.robots):
        index = routing.Start(r)
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if node < k:
                plans[robot].append(problem.tasks[served[node]])
            index = found.Value(routing.NextVar(index))
    wall = time.perf_counter() - started
    return Solution(plans, problem.on_time_count(plans), problem.on_time_weight(plans), "solved", wall)
