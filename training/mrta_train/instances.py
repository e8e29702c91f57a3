"""Instance files as `mrta scenario gen` writes them: the one reader the trainer, the
evaluation and the reference solvers share.

A folder of instances holds `instance-*.json` beside the map they name. Distances (grid cells,
`null` where unreachable) are in a file only when it was written with `--with-distances`. A task
may carry `robots` (only these may take it) and `priority` (its weight, 1 when absent).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PATTERN = "instance-*.json"


def instance_files(folder: str | Path) -> list[Path]:
    """The instance files of a folder in name order; a folder without any is an error."""
    files = sorted(Path(folder).glob(PATTERN))
    if not files:
        raise FileNotFoundError(f"{folder}: no {PATTERN} files (write them with `mrta scenario gen`)")
    return files


def map_size(path: str | Path) -> tuple[int, int]:
    """(width, height) from a MovingAI header (`type`, `height H`, `width W`)."""
    header = Path(path).read_text().split("\n")[:3]
    return int(header[2].split()[1]), int(header[1].split()[1])


@dataclass
class Instance:
    """One instance file as arrays (R robots, T tasks, P payload types). Cells are (x, y)."""

    path: Path
    map: Path  # the map file, resolved against the instance's folder
    speed: float
    payload_types: int
    robots: list[str]  # ids
    tasks: list[str]
    robot_cell: np.ndarray  # [R, 2] int
    task_cell: np.ndarray  # [T, 2] int
    capacity: np.ndarray  # [R, P]
    workload: np.ndarray  # [T]
    payload: np.ndarray  # [T] int
    deadline: np.ndarray  # [T]
    allowed: np.ndarray  # [R, T] bool: the task's `robots` list lets the robot take it
    priority: np.ndarray  # [T]
    robot_task: np.ndarray | None  # [R, T] grid distance, inf = unreachable; None without distances
    task_task: np.ndarray | None  # [T, T]


def _allowed(robots: list[str], tasks: list[dict]) -> np.ndarray:
    """[R, T]: robot r may take task t (t has no `robots` list, or its list names r)."""
    out = np.ones((len(robots), len(tasks)), dtype=bool)
    for t, task in enumerate(tasks):
        ids = task.get("robots")
        if ids is not None:
            out[:, t] = [r in ids for r in robots]
    return out


def _grid(rows, shape: tuple[int, int]) -> np.ndarray:
    return np.array([[np.inf if v is None else v for v in row] for row in rows], dtype=np.float64).reshape(shape)


def read(path: str | Path) -> Instance:
    """An instance file; its distances are None when the file has none."""
    path = Path(path)
    d = json.loads(path.read_text())
    n_robots, n_tasks = len(d["robots"]), len(d["tasks"])
    dist = d.get("distances")
    robots = [r["id"] for r in d["robots"]]
    return Instance(
        path=path,
        map=path.parent / d["map"],
        speed=float(d["speed"]),
        payload_types=int(d["payload_types"]),
        robots=robots,
        tasks=[t["id"] for t in d["tasks"]],
        robot_cell=np.array([r["cell"] for r in d["robots"]], dtype=np.int64).reshape(n_robots, 2),
        task_cell=np.array([t["cell"] for t in d["tasks"]], dtype=np.int64).reshape(n_tasks, 2),
        capacity=np.array([r["capacity"] for r in d["robots"]], dtype=np.float64),
        workload=np.array([t["workload"] for t in d["tasks"]], dtype=np.float64),
        payload=np.array([t["payload"] for t in d["tasks"]], dtype=np.int64),
        deadline=np.array([t["deadline"] for t in d["tasks"]], dtype=np.float64),
        allowed=_allowed(robots, d["tasks"]),
        priority=np.array([t.get("priority", 1.0) for t in d["tasks"]], dtype=np.float64),
        robot_task=None if dist is None else _grid(dist["robot_task"], (n_robots, n_tasks)),
        task_task=None if dist is None else _grid(dist["task_task"], (n_tasks, n_tasks)),
    )
