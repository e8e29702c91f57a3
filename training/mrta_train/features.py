"""Graph features, spec version 1 (docs/graph-features.md is the contract with the Rust side).

All times are normalised by the instance's largest deadline D, positions by the map size, and
distances by the map diagonal. t0 is the decision time (the decision robot's time).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from .env import Env

SPEC_VERSION = 1
EDGE_FEATURES = 4


def robot_feature_count(payload_types: int) -> int:
    return 9 + payload_types


def task_feature_count(payload_types: int) -> int:
    return 5 + payload_types


@dataclass
class Features:
    robot_x: torch.Tensor  # [B, R, 9 + P]
    task_x: torch.Tensor  # [B, T, 5 + P]
    edge_x: torch.Tensor  # [B, R, T, 4]
    edge_mask: torch.Tensor  # [B, R, T] bool: robot r and task t are joined
    action_mask: torch.Tensor  # [B, T] bool: valid tasks of the decision robot
    robot: torch.Tensor  # [B] long: the decision robot

    def select(self, idx) -> Features:
        """The states `idx` picks along the batch axis (a slice, indices or a bool mask)."""
        return Features(*[getattr(self, f.name)[idx] for f in fields(self)])

    @staticmethod
    def cat(parts: list[Features]) -> Features:
        """Batches of states one after the other."""
        return Features(*[torch.cat([getattr(p, f.name) for p in parts]) for f in fields(Features)])


def build(env: Env, robot: torch.Tensor, action_mask: torch.Tensor, dtype=torch.float32) -> Features:
    b = env.b
    B, R, _ = b.shape
    ar = torch.arange(B, device=robot.device)
    D = b.deadline.max(-1).values[:, None]  # [B, 1]
    t0 = env.time[ar, robot][:, None]  # [B, 1]
    size = b.map_size.to(b.workload.dtype)  # [B, 2]
    diag = size.pow(2).sum(-1).sqrt()[:, None, None]

    # robot positions: start cell, or the cell of its current / last task
    at_task = torch.gather(b.task_cell, 1, env.loc.clamp(min=0)[:, :, None].expand(B, R, 2))
    pos = torch.where((env.loc < 0)[:, :, None], b.robot_cell, at_task).to(size.dtype) / size[:, None, :]
    cap_max = b.capacity.amax(dim=(1, 2), keepdim=True).clamp(min=1e-9)
    idle = env.time <= t0
    moving = ~idle & (t0 < env.arrive)
    working = ~idle & ~moving
    is_decider = torch.zeros(B, R, dtype=torch.bool, device=robot.device)
    is_decider[ar, robot] = True
    robot_x = torch.cat(
        [
            pos,
            ((env.time - t0) / D)[..., None],
            (env.time / D)[..., None],
            b.capacity / cap_max,
            torch.stack([idle, moving, working, is_decider, env.active], -1).to(size.dtype),
        ],
        -1,
    )

    P = b.capacity.shape[-1]
    w_max = b.workload.amax(-1, keepdim=True).clamp(min=1e-9)
    work = torch.nn.functional.one_hot(b.payload, P).to(size.dtype) * (b.workload / w_max)[..., None]
    task_x = torch.cat(
        [
            b.task_cell.to(size.dtype) / size[:, None, :],
            (b.deadline / D)[..., None],
            ((b.deadline - t0) / D)[..., None],
            env.pending.to(size.dtype)[..., None],
            work,
        ],
        -1,
    )

    dist = env.dist_from_loc()  # [B, R, T]
    edge_mask = env.compatible & env.pending[:, None, :] & torch.isfinite(dist)
    d = torch.where(edge_mask, dist, torch.zeros_like(dist))
    travel = d / b.speed[:, None, None]
    service = torch.where(edge_mask, env.service, torch.zeros_like(dist))
    finish = env.time[:, :, None] + travel + service
    slack = ((b.deadline[:, None, :] - finish) / D[:, :, None]).clamp(-1.0, 1.0)
    edge_x = (
        torch.stack([1.0 - d / diag, travel / D[:, :, None], slack, service / D[:, :, None]], -1) * edge_mask[..., None]
    )
    return Features(
        robot_x=robot_x.to(dtype),
        task_x=task_x.to(dtype),
        edge_x=edge_x.to(dtype),
        edge_mask=edge_mask,
        action_mask=action_mask,
        robot=robot,
    )
