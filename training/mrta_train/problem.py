"""One instance file as plain arrays, for the reference solvers.

The simulator's rules (crates/mrta-core/src/sim/state.rs): a robot starts at its cell at time 0; going to task t
takes distance / speed, doing it takes workload / capacity[payload]; the task succeeds when it
finishes by its deadline. Robots may wait, tasks have no earliest start. A task with a `robots`
list may only be done by those robots; its priority is its weight in the weighted success rate.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import instances


@dataclass
class Problem:
    name: str
    robots: list[str]
    tasks: list[str]
    speed: float
    capacity: np.ndarray  # [R, P]
    workload: np.ndarray  # [T]
    payload: np.ndarray  # [T]
    deadline: np.ndarray  # [T]
    allowed: np.ndarray  # [R, T] bool: the task's `robots` list lets the robot take it
    priority: np.ndarray  # [T]
    robot_task: np.ndarray  # [R, T] grid distance, inf = unreachable
    task_task: np.ndarray  # [T, T]

    @classmethod
    def load(cls, path: str | Path) -> Problem:
        """An instance written by `mrta scenario gen --with-distances`."""
        inst = instances.read(path)
        if inst.robot_task is None:
            raise ValueError(f"{path}: no distances (write the set with `mrta scenario gen --with-distances`)")
        return cls(
            name=inst.path.name,
            robots=inst.robots,
            tasks=inst.tasks,
            speed=inst.speed,
            capacity=inst.capacity,
            workload=inst.workload,
            payload=inst.payload,
            deadline=inst.deadline,
            allowed=inst.allowed,
            priority=inst.priority,
            robot_task=inst.robot_task,
            task_task=inst.task_task,
        )

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.robots), len(self.tasks)

    def service(self) -> np.ndarray:
        """[R, T] time robot r needs at task t once there; inf when not equipped."""
        cap = self.capacity[:, self.payload]
        with np.errstate(divide="ignore"):
            return np.where(cap > 0, self.workload[None, :] / np.where(cap > 0, cap, 1.0), np.inf)

    def compatible(self) -> np.ndarray:
        """[R, T] robot r may take task t, is equipped for it and can reach it."""
        return self.allowed & np.isfinite(self.service()) & np.isfinite(self.robot_task)

    def on_time_weight(self, plans: dict[str, list[str]]) -> float:
        """The priorities of the tasks the plans finish by their deadlines, summed."""
        ti = {t: i for i, t in enumerate(self.tasks)}
        return float(sum(self.priority[ti[t]] for t in self.on_time_tasks(plans)))

    def on_time_count(self, plans: dict[str, list[str]]) -> int:
        """Tasks the plans finish by their deadlines, by the simulator's rules."""
        return len(self.on_time_tasks(plans))

    def on_time_tasks(self, plans: dict[str, list[str]]) -> list[str]:
        """The tasks (ids) the plans finish by their deadlines, by the simulator's rules."""
        ti = {t: i for i, t in enumerate(self.tasks)}
        svc = self.service()
        done = []
        for r, robot in enumerate(self.robots):
            time, prev = 0.0, None
            for tid in plans.get(robot, []):
                t = ti[tid]
                d = self.robot_task[r, t] if prev is None else self.task_task[prev, t]
                time += d / self.speed + svc[r, t]
                if time <= self.deadline[t]:
                    done.append(tid)
                prev = t
        return done


def plan_line(problem: Problem, plans: dict[str, list[str]], **solver) -> str:
    """One line of the plans file `mrta replay` reads."""
    return json.dumps({"instance": problem.name, "plans": plans, "solver": solver})
