"""The imitation teacher, a Rust policy. Either its own plans (`mrta eval --schedules`) are
replayed through the torch environment, so the trainer gets every decision state with the
teacher's action (behaviour cloning), or the student's plans are (DAgger): `mrta label` follows
them and records the teacher's choice at each of the student's states, and the replay pairs
each state the student visited with that choice."""

from __future__ import annotations

import json
import math
import subprocess
import tempfile
from functools import partial
from pathlib import Path

import torch

from .data import Batch
from .env import Env, edf_choice, finish_times, rollout
from .features import Features, build

JOBS = 2  # teacher processes at once: the machine's cores


def write_instances(batch: Batch, folder: Path, map_file: Path) -> list[Path]:
    """Batch -> instance JSON files the Rust CLI reads, with the batch's own distances: the
    Rust side then times every move as the torch environment does."""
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
            "distances": {"robot_task": _rows(batch.robot_task[b]), "task_task": _rows(batch.task_task[b])},
        }
        p = folder / f"instance-{b:05d}.json"
        p.write_text(json.dumps(inst))
        paths.append(p)
    return paths


def _rows(m: torch.Tensor) -> list[list[float | None]]:
    return [[float(v) if math.isfinite(v) else None for v in row] for row in m.tolist()]


def _teach(files: list[Path], command, jobs: int = JOBS) -> list[str]:
    """`command(folder, out) -> argv` run at once on `jobs` parts of the instance files (a
    teacher's search is one core's work), each part a folder of links to its files: the lines
    the parts write to `out`, in file order."""
    procs = []
    # the parts' folders in one of their own beside the files: several runs may share the files
    work = Path(tempfile.mkdtemp(prefix="parts-", dir=files[0].parent.parent))
    for k in range(jobs):
        part = files[len(files) * k // jobs : len(files) * (k + 1) // jobs]
        if not part:
            continue
        folder = work / f"part{k}"
        folder.mkdir()
        (folder / "map.map").symlink_to(files[0].parent / "map.map")
        for f in part:
            (folder / f.name).symlink_to(f)
        out = folder.with_suffix(".jsonl")
        argv = command(folder, out)
        procs.append((argv, out, subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)))
    lines = []
    for argv, out, proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"teacher failed: {' '.join(map(str, argv))}\n{err}")
        lines += out.read_text().splitlines()
    return lines


def teacher_schedules(
    batch: Batch, map_file: Path, mrta: str, *policies: str
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per policy, [B, R, T] task lists per robot from `mrta eval --policy POLICY` (-1 padded)
    and [B] the tasks each instance's schedule finishes on time; the instances written once."""
    B, R, T = batch.shape
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        files = write_instances(batch, Path(tmp) / "set", map_file)

        def command(policy: str, folder: Path, out: Path) -> list[str]:
            return [mrta, "eval", "--policy", policy, str(folder), "--schedules", str(out), "--cache-mb", "2048"]

        for policy in policies:
            plans = torch.full((B, R, T), -1, dtype=torch.long)
            success = torch.zeros(B, dtype=torch.long)
            for b, line in enumerate(_teach(files, partial(command, policy))):
                schedule = json.loads(line)
                success[b] = int(schedule["success"])
                for r, plan in enumerate(schedule["robots"]):
                    tasks = [int(v["task"][1:]) for v in plan["visits"]]
                    plans[b, r, : len(tasks)] = torch.tensor(tasks, dtype=torch.long)
            runs.append((plans, success))
    return runs


def teacher_plans(batch: Batch, map_file: Path, mrta: str, policy: str, tie: str = "") -> torch.Tensor:
    """`teacher_schedules`' plans. With a `tie` teacher, each instance's plan is the tie
    teacher's wherever it finishes as many tasks on time as `policy`'s: where the search
    gains nothing over a policy that decides one robot at a time, the student copies that one,
    whose choices it can reproduce, rather than a whole-fleet plan's arbitrary ones."""
    if not tie:
        return teacher_schedules(batch, map_file, mrta, policy)[0][0]
    (plans, success), (tied, tied_success) = teacher_schedules(batch, map_file, mrta, policy, tie)
    return torch.where((tied_success >= success)[:, None, None], tied, plans)


def plans_of(env: Env) -> torch.Tensor:
    """[B, R, T] the tasks each robot did in an episode of `env`, in order (-1 padded)."""
    B, R, T = env.b.shape
    order = torch.where(env.robot_of >= 0, env.order, torch.iinfo(torch.long).max)
    plans = torch.full((B, R, T), -1, dtype=torch.long)
    for b in range(B):
        for r in range(R):
            mine = (env.robot_of[b] == r).nonzero().squeeze(-1)
            seq = mine[order[b, mine].argsort()]
            plans[b, r, : len(seq)] = seq.cpu()
    return plans


def follow_labels(batch: Batch, plans: torch.Tensor, map_file: Path, mrta: str, teacher: str) -> torch.Tensor:
    """[B, R, T] the teacher's choice at each decision of each robot (its k-th at [b, r, k]; -1
    where it chose nothing or the robot made fewer) along `plans`, from `mrta label`."""
    B, R, T = batch.shape
    with tempfile.TemporaryDirectory() as tmp:
        files = write_instances(batch, Path(tmp) / "set", map_file)
        follow = Path(tmp) / "follow.jsonl"
        with follow.open("w") as fh:
            for b, f in enumerate(files):
                seqs = {f"r{r}": [f"t{t}" for t in plans[b, r].tolist() if t >= 0] for r in range(R)}
                fh.write(json.dumps({"instance": f.name, "plans": seqs}) + "\n")

        def command(folder: Path, out: Path) -> list[str]:
            return [mrta, "label", str(folder), "--follow", str(follow), "--teacher", teacher, "--out", str(out)]

        labels = torch.full((B, R, T), -1, dtype=torch.long)
        for b, line in enumerate(_teach(files, command)):
            for r in range(R):
                chosen = [-1 if t is None else int(t[1:]) for t in json.loads(line)["labels"][f"r{r}"]]
                labels[b, r, : len(chosen)] = torch.tensor(chosen, dtype=torch.long)
    return labels


def teacher_states(
    batch: Batch, plans: torch.Tensor, labels: torch.Tensor | None = None, skip_late: bool = False
) -> tuple[Features, torch.Tensor, Env]:
    """Replays `plans` through the env: every decision state with its target, the plan's
    action (the plans are the teacher's) or, given `labels` (`follow_labels` along these
    plans), the teacher's choice there; states whose label is not a valid task are left out.
    With `skip_late`, so are states where the target will be late while the robot could finish
    another task on time: a whole-fleet plan's way of giving a task up, which a policy that
    decides one robot at a time cannot copy."""
    B, R, T = batch.shape
    dev = batch.workload.device
    plans = plans.to(dev)
    ptr = torch.zeros(B, R, dtype=torch.long, device=dev)
    seen = torch.zeros(B, R, dtype=torch.long, device=dev)  # decisions so far, per robot
    ar = torch.arange(B, device=dev)
    states = []

    def choose(env, robot, mask):
        a = plans[ar, robot, ptr[ar, robot].clamp(max=T - 1)]
        live = mask.any(-1)
        # Float rounding can still reorder near-ties between the Rust side and this one: where
        # the plan has nothing valid left for this robot, fall back to EDF (as `mrta label`).
        off = live & ((a < 0) | ~mask.gather(1, a.clamp(min=0)[:, None]).squeeze(1))
        a = torch.where(off, edf_choice(env, robot, mask), a)
        ptr[ar, robot] += (live & ~off).long()
        target = a
        if labels is not None:
            target = labels.to(dev)[ar, robot, seen[ar, robot].clamp(max=T - 1)]
            live = live & (target >= 0) & mask.gather(1, target.clamp(min=0)[:, None]).squeeze(1)
        if skip_late:
            on_time = mask & (finish_times(env, robot) <= env.b.deadline)
            late = ~on_time.gather(1, target.clamp(min=0)[:, None]).squeeze(1)
            live = live & ~(late & on_time.any(-1))
        seen[ar, robot] += mask.any(-1).long()
        f = build(env, robot, mask)
        states.append((f.select(live), target[live]))
        return a.clamp(min=0)

    env = rollout(Env(batch), choose)
    return Features.cat([s for s, _ in states]), torch.cat([a for _, a in states]), env
