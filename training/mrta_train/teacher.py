"""The imitation teacher: a Rust policy's plans (`mrta eval --schedules`) replayed through the
torch environment, so the trainer gets every decision state with the teacher's action."""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import torch

from .data import Batch
from .env import Env, edf_choice, rollout
from .features import Features, build


def write_instances(batch: Batch, folder: Path, map_file: Path) -> list[Path]:
    """Batch -> instance JSON files the Rust CLI reads (distances recomputed there)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "map.map").write_text(map_file.read_text())
    paths = []
    for b in range(batch.shape[0]):
        inst = {
            "map": "map.map",
            "connectivity": 8,
            "speed": float(batch.speed[b]),
            "payload_types": int(batch.capacity.shape[-1]),
            "robots": [
                {"id": f"r{r}", "cell": batch.robot_cell[b, r].tolist(), "capacity": batch.capacity[b, r].tolist()}
                for r in range(batch.shape[1])
            ],
            "tasks": [
                {
                    "id": f"t{t}",
                    "cell": batch.task_cell[b, t].tolist(),
                    "workload": float(batch.workload[b, t]),
                    "payload": int(batch.payload[b, t]),
                    "deadline": float(batch.deadline[b, t]),
                    "priority": float(batch.priority[b, t]),
                    # only where the task has a list: an absent one lets any robot take it
                    **(
                        {"robots": [f"r{r}" for r in range(batch.shape[1]) if batch.allowed[b, r, t]]}
                        if not batch.allowed[b, :, t].all()
                        else {}
                    ),
                }
                for t in range(batch.shape[2])
            ],
        }
        p = folder / f"instance-{b:05d}.json"
        p.write_text(json.dumps(inst))
        paths.append(p)
    return paths


def teacher_plans(batch: Batch, map_file: Path, mrta: str, policy: str) -> torch.Tensor:
    """[B, R, T] task lists per robot from `mrta eval --policy POLICY` (-1 padded)."""
    B, R, T = batch.shape
    with tempfile.TemporaryDirectory() as tmp:
        write_instances(batch, Path(tmp) / "set", map_file)
        out = Path(tmp) / "schedules.jsonl"
        cmd = [mrta, "eval", "--policy", policy, str(Path(tmp) / "set"), "--schedules", str(out), "--cache-mb", "2048"]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise RuntimeError(f"teacher failed: {' '.join(cmd)}\n{res.stderr}")
        plans = torch.full((B, R, T), -1, dtype=torch.long)
        for b, line in enumerate(out.read_text().splitlines()):
            for r, plan in enumerate(json.loads(line)["robots"]):
                tasks = [int(v["task"][1:]) for v in plan["visits"]]
                plans[b, r, : len(tasks)] = torch.tensor(tasks, dtype=torch.long)
    return plans


def teacher_states(batch: Batch, plans: torch.Tensor) -> tuple[Features, torch.Tensor, Env]:
    """Replays the teacher's plans through the env: every decision state and its action."""
    B, R, T = batch.shape
    dev = batch.workload.device
    plans = plans.to(dev)
    ptr = torch.zeros(B, R, dtype=torch.long, device=dev)
    ar = torch.arange(B, device=dev)
    states = []

    def choose(env, robot, mask):
        a = plans[ar, robot, ptr[ar, robot].clamp(max=T - 1)]
        live = mask.any(-1)
        # The Rust teacher saw exact distances, the env the table's float32 ones: a near-tie
        # in robot times can reorder the last decisions. Where the plan has nothing valid
        # left for this robot, fall back to EDF.
        off = live & ((a < 0) | ~mask.gather(1, a.clamp(min=0)[:, None]).squeeze(1))
        a = torch.where(off, edf_choice(env, robot, mask), a)
        ptr[ar, robot] += (live & ~off).long()
        f = build(env, robot, mask)
        states.append((f.select(live), a[live]))
        return a.clamp(min=0)

    env = rollout(Env(batch), choose)
    return Features.cat([s for s, _ in states]), torch.cat([a for _, a in states]), env
