"""Instances as batched tensors: sampled from a Rust distance table, or read from instance JSON.

Python does no path planning. `mrta maps distances` writes `cells.npy` (int32 [N, 2], x and y of
the free cells of the map's largest component) and `distances.npy` (float32 [N, N], grid cells,
inf where unreachable); instances sampled here place robots and tasks on those cells with the
preset's parameters and gather their distances from the table.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch

from . import instances
from .instances import map_size
from .presets import BASIC_TYPES, SPECIFIC_TYPES, preset


@dataclass
class Batch:
    """A batch of instances of the same size (B instances, R robots, T tasks, P payload types).

    Distances are in grid cells, `inf` where unreachable. Cells are (x, y).
    """

    robot_cell: torch.Tensor  # [B, R, 2] long
    task_cell: torch.Tensor  # [B, T, 2] long
    capacity: torch.Tensor  # [B, R, P]
    workload: torch.Tensor  # [B, T]
    payload: torch.Tensor  # [B, T] long
    deadline: torch.Tensor  # [B, T]
    allowed: torch.Tensor  # [B, R, T] bool: the task's `robots` list lets the robot take it
    priority: torch.Tensor  # [B, T]
    robot_task: torch.Tensor  # [B, R, T]
    task_task: torch.Tensor  # [B, T, T]
    speed: torch.Tensor  # [B]
    map_size: torch.Tensor  # [B, 2] (width, height)

    @property
    def shape(self) -> tuple[int, int, int]:
        b, r, _ = self.capacity.shape
        return b, r, self.workload.shape[1]

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Batch:
        out = {}
        for f in fields(self):
            t = getattr(self, f.name)
            floating = t.is_floating_point()
            out[f.name] = t.to(device=device, dtype=dtype if (floating and dtype is not None) else t.dtype)
        return Batch(**out)

    def index(self, idx) -> Batch:
        return Batch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})


class DistanceTable:
    """The all-pairs table `mrta maps distances` writes, memory-mapped."""

    def __init__(self, folder: str | Path):
        folder = Path(folder)
        self.cells = np.load(folder / "cells.npy")
        self.dist = np.load(folder / "distances.npy", mmap_mode="r")
        n = len(self.cells)
        if self.dist.shape != (n, n):
            raise ValueError(f"{folder}: distances.npy is {self.dist.shape}, expected ({n}, {n}) for cells.npy")
        self.index = {(int(x), int(y)): i for i, (x, y) in enumerate(self.cells)}
        self.width, self.height = map_size(folder / "map.map")

    def __len__(self) -> int:
        return len(self.cells)

    def indices(self, cells) -> np.ndarray:
        """Table rows of (x, y) cells; a KeyError names a cell outside the table."""
        return np.array([self.index[(int(x), int(y))] for x, y in cells], dtype=np.int64)

    def gather(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """dist[rows[b, i], cols[b, j]] for each b: [B, I, J], float64."""
        return np.stack([np.asarray(self.dist[np.ix_(r, c)], dtype=np.float64) for r, c in zip(rows, cols)])


def sample_basic(table: DistanceTable, batch: int, robots: int, tasks: int, rng: np.random.Generator) -> Batch:
    """`basic`-preset instances: distinct cells of the table, the paper's uniform parameters."""
    p = preset("basic")
    picks = np.stack([rng.choice(len(table), size=robots + tasks, replace=False) for _ in range(batch)])
    r_idx, t_idx = picks[:, :robots], picks[:, robots:]
    cap = rng.uniform(*p.capacity, size=(batch, robots, 1))
    work = rng.uniform(*p.workload, size=(batch, tasks))
    dead = rng.uniform(*p.deadline, size=(batch, tasks))
    return Batch(
        robot_cell=torch.from_numpy(table.cells[r_idx]).long(),
        task_cell=torch.from_numpy(table.cells[t_idx]).long(),
        capacity=torch.from_numpy(cap),
        workload=torch.from_numpy(work),
        payload=torch.zeros(batch, tasks, dtype=torch.long),
        deadline=torch.from_numpy(dead),
        allowed=torch.ones(batch, robots, tasks, dtype=torch.bool),
        priority=torch.ones(batch, tasks, dtype=torch.float64),
        robot_task=torch.from_numpy(table.gather(r_idx, t_idx)),
        task_task=torch.from_numpy(table.gather(t_idx, t_idx)),
        speed=torch.full((batch,), p.speed, dtype=torch.float64),
        map_size=torch.tensor([[table.width, table.height]] * batch, dtype=torch.long),
    )


def _type_counts(robots: int, rng: np.random.Generator) -> list[int]:
    """Robots per specific type as the Rust preset draws them: each count in [lo, hi] (the
    paper's [2, 6] for 15 robots, scaled with the fleet), summing to `robots`."""
    lo = max(1, round(2 * robots / 15))
    hi = max(lo, round(6 * robots / 15))
    if not (lo * SPECIFIC_TYPES <= robots <= hi * SPECIFIC_TYPES):
        lo, hi = 1, robots
    while True:
        counts = list(rng.integers(lo, hi + 1, size=SPECIFIC_TYPES - 1))
        rest = robots - sum(counts)
        if lo <= rest <= hi:
            return counts + [rest]


def sample_payload(table: DistanceTable, batch: int, robots: int, tasks: int, rng: np.random.Generator) -> Batch:
    """`payload`-preset instances: two basic payload types every robot carries and four
    specific types of which each robot carries one; a quarter of the tasks need a basic type."""
    if robots < SPECIFIC_TYPES:
        raise ValueError(f"the payload preset needs at least {SPECIFIC_TYPES} robots, got {robots}")
    b = sample_basic(table, batch, robots, tasks, rng)
    p = preset("payload")
    cap = np.zeros((batch, robots, p.payload_types))
    for i in range(batch):
        kinds = np.repeat(np.arange(SPECIFIC_TYPES), _type_counts(robots, rng))
        cap[i, :, :BASIC_TYPES] = rng.uniform(*p.capacity, size=(robots, BASIC_TYPES))
        cap[i, np.arange(robots), BASIC_TYPES + kinds] = rng.uniform(*p.capacity, size=robots)
    n_basic = tasks // 4
    payload = np.concatenate(
        [
            rng.integers(0, BASIC_TYPES, size=(batch, n_basic)),
            BASIC_TYPES + rng.integers(0, SPECIFIC_TYPES, size=(batch, tasks - n_basic)),
        ],
        axis=1,
    )
    b.capacity = torch.from_numpy(cap)
    b.payload = torch.from_numpy(payload).long()
    return b


def restrict(batch: Batch, share: float, most: int, rng: np.random.Generator) -> Batch:
    """`batch` with `robots` lists, as `mrta scenario gen --allowed-share` draws them: each task,
    with probability `share`, may be taken by 1 to `most` of the robots equipped for it only."""
    B, R, T = batch.shape
    allowed = batch.allowed.clone()
    equipped = batch.capacity.gather(2, batch.payload[:, None, :].expand(B, R, T)) > 0
    for b, t in zip(*np.nonzero(rng.random((B, T)) < share)):
        able = equipped[b, :, t].nonzero().squeeze(-1).cpu().numpy()
        k = min(int(rng.integers(1, max(most, 1) + 1)), len(able))
        if k > 0:
            allowed[b, :, t] = False
            allowed[b, rng.choice(able, size=k, replace=False), t] = True
    return replace(batch, allowed=allowed)


def load_instances(paths, table: DistanceTable | None = None) -> Batch:
    """Instance JSON files (all the same size) as one batch. Distances come from the file's
    `distances`, else from `table`."""
    items = [instances.read(p) for p in paths]
    sizes = {(len(i.robots), len(i.tasks), i.payload_types) for i in items}
    if len(sizes) != 1:
        raise ValueError(f"instances differ in size (robots, tasks, payload types): {sorted(sizes)}")
    rt, tt = [], []
    for inst in items:
        if inst.robot_task is not None:
            rt.append(inst.robot_task)
            tt.append(inst.task_task)
        elif table is not None:
            ri, ti = table.indices(inst.robot_cell), table.indices(inst.task_cell)
            rt.append(table.gather(ri[None], ti[None])[0])
            tt.append(table.gather(ti[None], ti[None])[0])
        else:
            raise ValueError(f"{inst.path}: no distances in the file and no table given")

    def stack(name: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([getattr(i, name) for i in items]))

    return Batch(
        robot_cell=stack("robot_cell"),
        task_cell=stack("task_cell"),
        capacity=stack("capacity"),
        workload=stack("workload"),
        payload=stack("payload"),
        deadline=stack("deadline"),
        allowed=stack("allowed"),
        priority=stack("priority"),
        robot_task=torch.from_numpy(np.stack(rt)),
        task_task=torch.from_numpy(np.stack(tt)),
        speed=torch.tensor([i.speed for i in items], dtype=torch.float64),
        map_size=torch.tensor([list(map_size(i.map)) for i in items], dtype=torch.long),
    )
