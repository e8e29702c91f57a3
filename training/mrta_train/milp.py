"""CLIP-MRTA: the paper's mixed-integer program (eq. 1-10), solved with HiGHS under a time limit.

Variables: y[r,s,i] = 1 when robot r does task i as its s-th task (only for robots equipped for
i's payload that can reach it: the payload constraint, eq. 9, by elimination; a task's `robots`
list fixes the others' y to 0 the same way); x_i = 1 when task i succeeds; c[r,s] >= 0 the
completion time of r's s-th task (its start is c[r,s] minus the service time). Maximise
sum p_i x_i (p_i the task's priority, 1 unless the instance says otherwise) subject to

    sum_{r,s} y[r,s,i] = x_i                      a task is done at most once, and only to succeed
    sum_i y[r,s,i] <= 1                           one task per slot
    sum_i y[r,s+1,i] <= sum_i y[r,s,i]            slots fill in order
    c[r,1] >= sum_i y[r,1,i] (d(r,i)/v + w_i/q_ri)
    c[r,s] >= c[r,s-1] + d(j,i)/v + w_i/q_ri - M (2 - y[r,s-1,j] - y[r,s,i])
    c[r,s] <= D_i + M (1 - y[r,s,i])              on time

with M = 2 max deadline. The slots per robot are bounded by how many of its shortest services
fit before the latest deadline, which no on-time sequence can exceed, so the bound loses no
solution. The model has R * S * T^2 sequencing rows: it is only practical on small instances.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .problem import Problem


@dataclass
class Solution:
    plans: dict[str, list[str]]
    on_time: int  # the incumbent's on-time tasks, re-derived from its plans
    on_time_weight: float  # their priorities summed: the objective (on_time when every priority is 1)
    bound: float  # HiGHS's dual bound on the objective
    gap: float  # (bound - on_time_weight) / max(bound, 1)
    status: str
    rows: int
    wall_s: float


def slots(problem: Problem) -> np.ndarray:
    """Per robot, the most tasks it could finish on time in any order."""
    svc = np.where(problem.compatible(), problem.service(), np.inf)
    horizon = problem.deadline.max()
    out = []
    for r in range(problem.shape[0]):
        s = np.sort(svc[r][np.isfinite(svc[r])])
        out.append(int(np.searchsorted(np.cumsum(s), horizon, side="right")))
    return np.array(out)


def size(problem: Problem) -> int:
    """Rows the model would have (to decide whether to build it at all)."""
    ok = problem.compatible()
    pairs = ok.sum(axis=1) ** 2
    s = slots(problem)
    return int((np.maximum(s - 1, 0) * pairs).sum() + 3 * s.sum() * problem.shape[1])


def solve(problem: Problem, time_limit_s: float, threads: int = 1) -> Solution:
    import highspy

    started = time.perf_counter()
    n_robots, n_tasks = problem.shape
    ok = problem.compatible()
    svc = problem.service()
    travel0 = problem.robot_task / problem.speed
    travel = problem.task_task / problem.speed
    big_m = 2.0 * problem.deadline.max()
    s_max = slots(problem)

    # columns: y (one per robot, slot, compatible task), then x per task, then c per (robot, slot)
    y = {}
    for r in range(n_robots):
        for s in range(s_max[r]):
            for i in np.flatnonzero(ok[r]):
                y[r, s, int(i)] = len(y)
    x0 = len(y)
    c0 = x0 + n_tasks
    c = {}
    for r in range(n_robots):
        for s in range(s_max[r]):
            c[r, s] = c0 + len(c)
    n_cols = c0 + len(c)

    rows_lo, rows_hi, starts, index, value = [], [], [0], [], []

    def row(cols: list[int], vals: list[float], lo: float, hi: float) -> None:
        index.extend(cols)
        value.extend(vals)
        starts.append(len(index))
        rows_lo.append(lo)
        rows_hi.append(hi)

    inf = highspy.kHighsInf
    by_task: dict[int, list[int]] = {i: [] for i in range(n_tasks)}
    for (r, s, i), col in y.items():
        by_task[i].append(col)
    for i in range(n_tasks):
        row(by_task[i] + [x0 + i], [1.0] * len(by_task[i]) + [-1.0], 0.0, 0.0)
    for r in range(n_robots):
        tasks_r = [int(i) for i in np.flatnonzero(ok[r])]
        for s in range(s_max[r]):
            row([y[r, s, i] for i in tasks_r], [1.0] * len(tasks_r), -inf, 1.0)
            if s + 1 < s_max[r]:
                row(
                    [y[r, s + 1, i] for i in tasks_r] + [y[r, s, i] for i in tasks_r],
                    [1.0] * len(tasks_r) + [-1.0] * len(tasks_r),
                    -inf,
                    0.0,
                )
            for i in tasks_r:
                # on time: c <= D_i + M (1 - y)  ->  c + M y <= D_i + M
                row([c[r, s], y[r, s, i]], [1.0, big_m], -inf, problem.deadline[i] + big_m)
        if s_max[r] > 0:
            # the first task: c[r,0] - sum_i y (d/v + w/q) >= 0
            row(
                [c[r, 0]] + [y[r, 0, i] for i in tasks_r],
                [1.0] + [-(travel0[r, i] + svc[r, i]) for i in tasks_r],
                0.0,
                inf,
            )
        for s in range(1, s_max[r]):
            for j in tasks_r:
                for i in tasks_r:
                    if i == j:
                        continue
                    # c[s] - c[s-1] - M y[s-1,j] - M y[s,i] >= d/v + w/q - 2M
                    row(
                        [c[r, s], c[r, s - 1], y[r, s - 1, j], y[r, s, i]],
                        [1.0, -1.0, -big_m, -big_m],
                        travel[j, i] + svc[r, i] - 2 * big_m,
                        inf,
                    )

    lp = highspy.HighsLp()
    lp.num_col_ = n_cols
    lp.num_row_ = len(rows_lo)
    cost = np.zeros(n_cols)
    cost[x0 : x0 + n_tasks] = problem.priority
    lp.col_cost_ = cost
    lower = np.zeros(n_cols)
    upper = np.ones(n_cols)
    upper[c0:] = big_m * max(1, n_tasks)
    lp.col_lower_ = lower
    lp.col_upper_ = upper
    lp.row_lower_ = np.array(rows_lo)
    lp.row_upper_ = np.array(rows_hi)
    lp.sense_ = highspy.ObjSense.kMaximize
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array(starts, dtype=np.int32)
    lp.a_matrix_.index_ = np.array(index, dtype=np.int32)
    lp.a_matrix_.value_ = np.array(value, dtype=float)
    lp.a_matrix_.num_col_ = n_cols
    lp.a_matrix_.num_row_ = len(rows_lo)
    lp.integrality_ = [highspy.HighsVarType.kInteger] * c0 + [highspy.HighsVarType.kContinuous] * len(c)
    h = highspy.Highs()
    h.silent()
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("threads", threads)
    h.setOptionValue("mip_rel_gap", 0.0)
    h.passModel(lp)
    h.run()
    status = h.modelStatusToString(h.getModelStatus())
    info = h.getInfo()
    plans: dict[str, list[str]] = {r: [] for r in problem.robots}
    if info.primal_solution_status >= 2:  # a feasible incumbent
        values = np.asarray(h.getSolution().col_value)
        for r, robot in enumerate(problem.robots):
            for s in range(s_max[r]):
                chosen = [i for i in np.flatnonzero(ok[r]) if values[y[r, s, int(i)]] > 0.5]
                if chosen:
                    plans[robot].append(problem.tasks[int(chosen[0])])
    on_time, weight = problem.on_time_count(plans), problem.on_time_weight(plans)
    total = float(problem.priority.sum())
    bound = min(float(info.mip_dual_bound) if np.isfinite(info.mip_dual_bound) else total, total)
    gap = (bound - weight) / max(bound, 1.0)
    return Solution(plans, on_time, weight, bound, gap, status, len(rows_lo), time.perf_counter() - started)
