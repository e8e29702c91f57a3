"""The routing formulation the three routing solvers share (OR-Tools, PyVRP, VROOM), so that
they solve the same problem and differ only in their search.

A routing solver has one service time per stop, but here it depends on the robot (workload /
capacity). So each robot gets its own routing profile whose arc into a task costs the travel
there *plus that robot's service time at it*: the time a route reaches a task is then the time
the task is finished, and the deadline is that stop's latest time. Routes are open (they end at a
dummy node every arc into which is free), every task is optional, and only tasks some robot can
finish on time alone are offered. Times are integer milli-units rounded up (deadlines rounded
down), so a plan that meets a rounded deadline meets the real one; `mrta replay` scores every
plan anyway.

Nodes: the offered tasks 0..k-1, the robots' start cells k..k+R-1, then the shared end k+R.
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


@dataclass
class Formulation:
    problem: Problem
    served: list[int]  # the offered tasks (problem indices), node b is task served[b]
    ok: np.ndarray  # [R, k] robot r may take node b: allowed, equipped and able to reach it
    transit: list[np.ndarray]  # per robot [n, n] int64: travel plus service at the destination
    deadline: np.ndarray  # [k] int64, the latest finish at each task node
    horizon: int  # past every deadline
    big: int  # an arc's transit where the robot may not go: no route can take it
    started: float  # perf_counter when the formulation began, for the solve's wall time

    @property
    def k(self) -> int:
        return len(self.served)

    @property
    def robots(self) -> int:
        return self.problem.shape[0]

    @property
    def end(self) -> int:
        return self.k + self.robots

    @property
    def nodes(self) -> int:
        return self.end + 1

    def start(self, r: int) -> int:
        return self.k + r

    def solution(self, routes: list[list[int]], status: str) -> Solution:
        """Routes (task nodes per robot, in order) as the task ids per robot, scored by the
        problem's own rules."""
        p = self.problem
        plans = {robot: [p.tasks[self.served[b]] for b in nodes] for robot, nodes in zip(p.robots, routes)}
        wall = time.perf_counter() - self.started
        return Solution(plans, p.on_time_count(plans), p.on_time_weight(plans), status, wall)

    def empty(self, status: str) -> Solution:
        return self.solution([[] for _ in range(self.robots)], status)


def formulate(problem: Problem) -> Formulation:
    started = time.perf_counter()
    n_robots, n_tasks = problem.shape
    svc = problem.service()
    compatible = problem.compatible()
    # only tasks some robot can do on time alone can be scheduled on time
    alone = np.where(compatible, problem.robot_task / problem.speed + svc, np.inf)
    served = [t for t in range(n_tasks) if (alone[:, t] <= problem.deadline[t]).any()]
    k = len(served)
    horizon = math.ceil(problem.deadline.max() * SCALE) + 1 if n_tasks else 1
    big = 10 * horizon
    ok = compatible[:, served]
    origin = np.vstack(
        [problem.task_task[np.ix_(served, served)], problem.robot_task[:, served], np.zeros((1, k))]
    )  # rows: tasks, robot starts, the end
    transit = []
    for r in range(n_robots):
        x = np.ceil((origin / problem.speed + svc[r, served]) * SCALE)
        x = np.where(np.isfinite(x) & ok[r][None, :], x, big).astype(np.int64)
        m = np.zeros((k + n_robots + 1, k + n_robots + 1), dtype=np.int64)
        m[:, :k] = x  # arriving at a robot start or the end costs nothing
        transit.append(m)
    deadline = np.floor(problem.deadline[served] * SCALE).astype(np.int64)
    return Formulation(problem, served, ok, transit, deadline, horizon, big, started)
