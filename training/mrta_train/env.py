"""The allocation MDP as a batched torch environment, step for step the Rust simulator
(crates/mrta-core/src/sim/state.rs is the reference):

- the decision robot is the active robot with the smallest time, ties to the lowest index;
- valid tasks are pending, allowed (the task's `robots` list), payload-compatible and
  reachable; a robot with none retires;
- assigning task t to robot r: arrive = time_r + d / speed, finish = arrive + workload_t /
  capacity_r[payload_t]; the robot moves to the task and its time becomes finish;
- the episode ends when no task is pending or no robot is active.

Everything is a tensor over the batch: no Python loop over instances.
"""

from __future__ import annotations

import torch

from .data import Batch


class Env:
    def __init__(self, batch: Batch):
        self.b = batch
        B, R, T = batch.shape
        dt, dev = batch.workload.dtype, batch.workload.device
        self.time = torch.zeros(B, R, dtype=dt, device=dev)
        self.arrive = torch.zeros(B, R, dtype=dt, device=dev)  # arrival at the current task
        self.loc = torch.full((B, R), -1, dtype=torch.long, device=dev)  # -1: start cell
        self.active = torch.ones(B, R, dtype=torch.bool, device=dev)
        self.pending = torch.ones(B, T, dtype=torch.bool, device=dev)
        self.finish = torch.full((B, T), float("nan"), dtype=dt, device=dev)
        self.robot_of = torch.full((B, T), -1, dtype=torch.long, device=dev)
        self.order = torch.full((B, T), -1, dtype=torch.long, device=dev)  # decision step of each task
        self.steps = 0
        # capacity of each robot for each task's payload: [B, R, T]
        self.cap = torch.gather(batch.capacity, 2, batch.payload[:, None, :].expand(B, R, T))
        self.compatible = (self.cap > 0) & batch.allowed
        self.service = torch.where(self.compatible, batch.workload[:, None, :] / self.cap, torch.inf)

    def dist_from_loc(self) -> torch.Tensor:
        """[B, R, T]: distance from each robot's location to each task."""
        b = self.b
        B, R, T = b.shape
        at_task = self.loc.clamp(min=0)
        from_task = torch.gather(b.task_task, 1, at_task[:, :, None].expand(B, R, T))
        return torch.where((self.loc < 0)[:, :, None], b.robot_task, from_task)

    def masks(self) -> torch.Tensor:
        """[B, R, T]: valid tasks of every robot (pending, compatible, reachable)."""
        return self.pending[:, None, :] & self.compatible & torch.isfinite(self.dist_from_loc())

    def decision(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Retires robots without valid tasks, then returns (robot [B], its mask [B, T],
        done [B]). For a finished instance the robot is 0 and the mask all false."""
        masks = self.masks()
        self.active &= masks.any(-1)
        done = ~self.active.any(-1) | ~self.pending.any(-1)
        t = torch.where(self.active, self.time, torch.inf)
        robot = torch.argmin(t, dim=-1)  # first of equal minima: lowest index
        robot = torch.where(done, 0, robot)
        mask = masks[torch.arange(len(robot)), robot] & ~done[:, None]
        return robot, mask, done

    def step(self, robot: torch.Tensor, task: torch.Tensor, done: torch.Tensor) -> None:
        """Robot `robot[b]` does task `task[b]` wherever not `done[b]`."""
        b = self.b
        ar = torch.arange(len(robot), device=robot.device)
        live = ~done
        d = self.dist_from_loc()[ar, robot, task]
        arrive = self.time[ar, robot] + d / b.speed
        finish = arrive + self.service[ar, robot, task]
        r, t, ar = robot[live], task[live], ar[live]
        self.time[ar, r] = finish[live]
        self.arrive[ar, r] = arrive[live]
        self.loc[ar, r] = t
        self.pending[ar, t] = False
        self.finish[ar, t] = finish[live]
        self.robot_of[ar, t] = r
        self.order[ar, t] = self.steps
        self.steps += 1

    def success(self) -> torch.Tensor:
        """[B, T]: done by the deadline."""
        return torch.nan_to_num(self.finish, nan=torch.inf) <= self.b.deadline

    def success_rate(self) -> torch.Tensor:
        return self.success().double().mean(-1)

    def weighted_success_rate(self) -> torch.Tensor:
        """The priorities of the tasks done on time over all the tasks' priorities."""
        p = self.b.priority.double()
        return (self.success().double() * p).sum(-1) / p.sum(-1)

    def reward(self) -> torch.Tensor:
        """Eq. 12-14 as in crates/mrta-core/src/sim/schedule.rs: exp(-sum_r C_r / D_max) when every task is on
        time, else -sum over failed tasks of C_i / D_i, a never-assigned task counting -1."""
        ok = self.success()
        ratio = torch.where(torch.isnan(self.finish), torch.ones_like(self.finish), self.finish / self.b.deadline)
        penalty = -(ratio * ~ok).sum(-1)
        d_max = self.b.deadline.max(-1).values
        bonus = torch.exp(-self.time.sum(-1) / d_max)
        return torch.where(ok.all(-1), bonus, penalty)


def finish_times(env: Env, robot: torch.Tensor) -> torch.Tensor:
    """[B, T]: when the decision robot would finish each task if it went there next."""
    ar = torch.arange(len(robot), device=robot.device)
    return env.time[ar, robot][:, None] + env.dist_from_loc()[ar, robot] / env.b.speed[:, None] + env.service[ar, robot]


def edf_choice(env: Env, robot: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """EDF as in crates/mrta-core/src/policy: earliest deadline among the valid tasks the robot can still finish
    on time, else the earliest deadline among the valid ones; equal deadlines to the higher
    priority, then to the lowest index."""
    b = env.b
    on_time = mask & (finish_times(env, robot) <= b.deadline)
    pool = torch.where(on_time.any(-1, keepdim=True), on_time, mask)
    deadline = torch.where(pool, b.deadline, torch.inf)
    earliest = pool & (deadline == deadline.min(-1, keepdim=True).values)
    # argmax gives the first of equal maxima: the lowest index
    return torch.argmax(torch.where(earliest, b.priority, -torch.inf), dim=-1)


def rollout(env: Env, choose) -> Env:
    """Runs every instance to the end; `choose(env, robot, mask) -> task [B]`."""
    while True:
        robot, mask, done = env.decision()
        if done.all():
            return env
        task = choose(env, robot, mask)
        env.step(robot, task, done)
