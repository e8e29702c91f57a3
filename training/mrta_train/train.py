"""Training: imitation warm start (optional) then REINFORCE with a greedy rollout baseline.

    mrta-train --config training/configs/cpu-basic.json [--set key=value ...]

The paper's recipe is REINFORCE from scratch (Kool et al.'s rollout baseline: the candidate
replaces the baseline when its greedy reward on the baseline set is higher with a one-sided
paired t-test p < 0.05). On CPU that is too slow to reach a useful policy, so the CPU recipe
first imitates a teacher (BiG-MRTA decisions from the Rust CLI, replayed through the torch
environment) and fine-tunes with REINFORCE at a small learning rate: a documented deviation.

Writes OUT/config.json, OUT/log.csv (one row per epoch), OUT/last.pt (resumable) and
OUT/best.pt (best validation success).
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import subprocess
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy import stats
from tqdm import tqdm

from .data import BASIC_TYPES, SPECIFIC_TYPES, Batch, DistanceTable, load_instances, sample_basic, sample_payload
from .env import Env, edf_choice
from .export import git_commit
from .features import EDGE_FEATURES, SPEC_VERSION, Features, build, robot_feature_count, task_feature_count
from .model import E2AN

REPO = Path(__file__).resolve().parents[2]
SAMPLERS = {"basic": sample_basic, "payload": sample_payload}
PAYLOAD_TYPES = {"basic": 1, "payload": BASIC_TYPES + SPECIFIC_TYPES}


def repo_path(p: str) -> Path:
    """Paths in configs are relative to the repository root."""
    return Path(p) if Path(p).is_absolute() else REPO / p


def instance_files(folder: Path) -> list[Path]:
    files = sorted(folder.glob("instance-*.json"))
    if not files:
        raise FileNotFoundError(f"{folder}: no instance-*.json files (write them with `mrta scenario gen`)")
    return files


@dataclass
class Config:
    table: str = "data/maze-128-128-10@100"  # written by `mrta maps distances`
    val: list[str] = field(default_factory=list)  # folders written by `mrta scenario gen`
    preset: str = "basic"  # the instance preset the trainer samples: basic or payload
    out: str = "training/runs/cpu-basic"
    robots: list[int] = field(default_factory=lambda: [7])  # a batch draws one of these counts
    tasks: int = 100
    batch: int = 128
    hidden: int = 128
    heads: int = 8
    layers: int = 2
    edge_dim: int = 32
    encoder: str = "e2hgat"
    decoder: str = "attention"
    teacher: str = "bigmrta"  # imitation teacher: a policy of `mrta eval`, or "none"
    imitation_epochs: int = 0
    imitation_instances: int = 1024  # per epoch
    imitation_lr: float = 1e-3
    minibatch: int = 1024  # states per imitation step
    reinforce_epochs: int = 0
    reinforce_instances: int = 1024  # per epoch
    lr: float = 1e-4
    grad_clip: float = 1.0
    baseline_instances: int = 256
    budget_minutes: float = 60.0
    seed: int = 0
    mrta: str = ""  # the mrta binary (default target/release/mrta)
    threads: int = 2
    device: str = "cpu"  # "cuda" for the GPU recipe


# ---------------------------------------------------------------- rollouts


def _features_cat(feats: list[Features]) -> Features:
    return Features(*[torch.cat([getattr(f, k) for f in feats]) for k in Features.__dataclass_fields__])


def policy_choice(model: E2AN, greedy: bool, generator: torch.Generator | None = None, store: list | None = None):
    """A `choose(env, robot, mask)` that runs the model; with `store`, keeps each step's
    features and chosen actions (live instances only)."""

    def choose(env: Env, robot, mask):
        f = build(env, robot, mask)
        live = mask.any(-1)
        safe = torch.where(live[:, None], mask, torch.ones_like(mask))
        logits = model(f.robot_x, f.task_x, f.edge_x, f.edge_mask, safe, f.robot)
        if greedy:
            a = logits.argmax(-1)
        else:
            # sampled on the CPU, where the seeded generator lives, whatever the model's device
            probs = torch.softmax(logits, -1).cpu()
            a = torch.multinomial(probs, 1, generator=generator).squeeze(-1).to(logits.device)
        if store is not None:
            store.append((_select(f, live), a[live], live))
        return a

    return choose


def _select(f: Features, idx) -> Features:
    return Features(*[getattr(f, k)[idx] for k in Features.__dataclass_fields__])


def run(env: Env, choose) -> Env:
    while True:
        robot, mask, done = env.decision()
        if done.all():
            return env
        env.step(robot, choose(env, robot, mask), done)


@torch.no_grad()
def evaluate(model: E2AN, batch: Batch, chunk: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Greedy success rate and reward per instance."""
    model.eval()
    rates, rewards = [], []
    for i in range(0, batch.shape[0], chunk):
        env = run(Env(batch.index(slice(i, i + chunk))), policy_choice(model, greedy=True))
        rates.append(env.success_rate())
        rewards.append(env.reward())
    return torch.cat(rates), torch.cat(rewards)


# ---------------------------------------------------------------- teacher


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
                }
                for t in range(batch.shape[2])
            ],
        }
        p = folder / f"instance-{b:05d}.json"
        p.write_text(json.dumps(inst))
        paths.append(p)
    return paths


def teacher_plans(cfg: Config, batch: Batch, map_file: Path) -> torch.Tensor:
    """[B, R, T] task lists per robot from `mrta eval --policy TEACHER` (-1 padded)."""
    B, R, T = batch.shape
    with tempfile.TemporaryDirectory() as tmp:
        write_instances(batch, Path(tmp) / "set", map_file)
        out = Path(tmp) / "schedules.jsonl"
        cmd = [cfg.mrta, "eval", "--policy", cfg.teacher, str(Path(tmp) / "set"), "--schedules", str(out),
               "--cache-mb", "2048"]
        res = subprocess.run(cmd, capture_output=True, text=True)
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
        states.append((_select(f, live), a[live]))
        return a.clamp(min=0)

    env = run(Env(batch), choose)
    return _features_cat([s for s, _ in states]), torch.cat([a for _, a in states]), env


# ---------------------------------------------------------------- training loop


class Trainer:
    def __init__(self, cfg: Config):
        self.cfg = cfg
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.table = DistanceTable(repo_path(cfg.table))
        self.map_file = repo_path(cfg.table) / "map.map"
        self.out = repo_path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        if cfg.preset not in SAMPLERS:
            raise ValueError(f"preset {cfg.preset!r}: expected one of {sorted(SAMPLERS)}")
        P = PAYLOAD_TYPES[cfg.preset]
        self.model = E2AN(
            robot_feature_count(P), task_feature_count(P), EDGE_FEATURES, hidden=cfg.hidden, heads=cfg.heads,
            layers=cfg.layers, edge_dim=cfg.edge_dim, encoder=cfg.encoder, decoder=cfg.decoder,
        )
        self.device = torch.device(cfg.device)
        self.model.to(self.device)
        self.val = [
            (Path(v).name, load_instances(instance_files(repo_path(v)), self.table).to(device=self.device))
            for v in cfg.val
        ]
        self.epoch, self.best, self.phase = 0, -1.0, "imitation"
        self.baseline = None
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.imitation_lr)
        self.start = time.time()
        if (self.out / "last.pt").exists():
            self.load(self.out / "last.pt")

    # -------------------------------------------------------- checkpoints

    def state(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "model_config": self.model.config,
            "opt": self.opt.state_dict(),
            "baseline": None if self.baseline is None else self.baseline.state_dict(),
            "epoch": self.epoch,
            "phase": self.phase,
            "best": self.best,
            "rng": self.rng.bit_generator.state,
            "gen": self.gen.get_state(),
            "config": asdict(self.cfg),
        }

    def load(self, path: Path) -> None:
        ck = torch.load(path, map_location=self.device, weights_only=False)
        self.model.load_state_dict(ck["model"])
        self.epoch, self.phase, self.best = ck["epoch"], ck["phase"], ck["best"]
        if self.phase == "reinforce":
            self.opt = torch.optim.Adam(self.model.parameters(), lr=self.cfg.lr)
            self.baseline = copy.deepcopy(self.model)
            if ck["baseline"] is not None:
                self.baseline.load_state_dict(ck["baseline"])
        self.opt.load_state_dict(ck["opt"])
        self.rng.bit_generator.state = ck["rng"]
        self.gen.set_state(ck["gen"])
        print(f"resumed from {path}: epoch {self.epoch}, phase {self.phase}, best {self.best:.4f}")

    def save(self, val_success: float) -> None:
        torch.save(self.state(), self.out / "last.pt.tmp")
        (self.out / "last.pt.tmp").replace(self.out / "last.pt")
        if val_success > self.best:
            self.best = val_success
            ck = self.state()
            ck["card"] = self.card(val_success)
            torch.save(ck, self.out / "best.pt")

    def card(self, val_success: float) -> dict:
        return {
            "feature_spec_version": SPEC_VERSION,
            "payload_types": PAYLOAD_TYPES[self.cfg.preset],
            "trained_from_commit": git_commit(),
            "training": asdict(self.cfg),
            "epochs": self.epoch,
            "phase": self.phase,
            "validation_success_rate": val_success,
            "training_minutes": round((time.time() - self.start) / 60, 1),
        }

    # -------------------------------------------------------- epochs

    def sample(self, n: int, rng: np.random.Generator | None = None) -> Batch:
        """n fresh instances of the preset, one robot count of the config for the whole batch."""
        rng = self.rng if rng is None else rng
        robots = int(rng.choice(self.cfg.robots))
        return SAMPLERS[self.cfg.preset](self.table, n, robots, self.cfg.tasks, rng).to(device=self.device)

    def imitation_epoch(self) -> float:
        cfg, model = self.cfg, self.model
        model.train()
        losses = []
        chunks = math.ceil(cfg.imitation_instances / cfg.batch)
        for _ in tqdm(range(chunks), desc=f"epoch {self.epoch} imitation", leave=False):
            batch = self.sample(cfg.batch)
            feats, actions, _ = teacher_states(batch, teacher_plans(cfg, batch, self.map_file))
            order = torch.randperm(len(actions), generator=self.gen)
            for i in range(0, len(order), cfg.minibatch):
                idx = order[i : i + cfg.minibatch].to(self.device)
                f = _select(feats, idx)
                logits = model(f.robot_x, f.task_x, f.edge_x, f.edge_mask, f.action_mask, f.robot)
                loss = torch.nn.functional.cross_entropy(logits, actions[idx])
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                self.opt.step()
                losses.append(loss.item())
        return float(np.mean(losses))

    def baseline_set(self) -> Batch:
        rng = np.random.default_rng(self.cfg.seed + 1_000_003 * (self.epoch + 1))
        return self.sample(self.cfg.baseline_instances, rng)

    def reinforce_epoch(self) -> float:
        cfg, model = self.cfg, self.model
        losses = []
        chunks = math.ceil(cfg.reinforce_instances / cfg.batch)
        for _ in tqdm(range(chunks), desc=f"epoch {self.epoch} reinforce", leave=False):
            batch = self.sample(cfg.batch).to(torch.float64)
            model.eval()
            store: list = []
            with torch.no_grad():
                env = run(Env(batch), policy_choice(model, greedy=False, generator=self.gen, store=store))
                base = run(Env(batch), policy_choice(self.baseline, greedy=True)).reward()
            adv = (env.reward() - base).float()
            model.train()
            self.opt.zero_grad()
            for f, a, live in store:
                idx = live.nonzero().squeeze(-1)
                logits = model(f.robot_x, f.task_x, f.edge_x, f.edge_mask, f.action_mask, f.robot)
                logp = torch.log_softmax(logits, -1).gather(1, a[:, None]).squeeze(1)
                loss = -(adv[idx] * logp).sum() / batch.shape[0]
                loss.backward()
                losses.append(loss.item())
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            self.opt.step()
        # Kool et al.: the candidate replaces the baseline if better on the baseline set (p < 0.05)
        bset = self.baseline_set()
        _, cand = evaluate(model, bset)
        _, base = evaluate(self.baseline, bset)
        if cand.mean() > base.mean():
            p = stats.ttest_rel(cand.cpu().numpy(), base.cpu().numpy(), alternative="greater").pvalue
            if p < 0.05:
                self.baseline.load_state_dict(model.state_dict())
                print(f"epoch {self.epoch}: baseline replaced (p = {p:.3g})")
        return float(np.sum(losses))

    def validate(self) -> dict:
        out = {}
        for name, batch in self.val:
            rates, rewards = evaluate(self.model, batch)
            out[f"val_{name}_median"] = float(rates.median())
            out[f"val_{name}_mean"] = float(rates.mean())
            out[f"val_{name}_reward"] = float(rewards.mean())
        return out

    def fit(self) -> None:
        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        log = self.out / "log.csv"
        total = cfg.imitation_epochs + cfg.reinforce_epochs
        while self.epoch < total:
            if (time.time() - self.start) / 60 > cfg.budget_minutes:
                print(f"time budget of {cfg.budget_minutes} minutes reached at epoch {self.epoch}")
                break
            if self.epoch >= cfg.imitation_epochs and self.phase != "reinforce":
                self.phase = "reinforce"
                self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
                self.baseline = copy.deepcopy(self.model)  # the rollout baseline starts from the warm start
            t0 = time.time()
            loss = self.imitation_epoch() if self.phase == "imitation" else self.reinforce_epoch()
            self.epoch += 1
            row = {"epoch": self.epoch, "phase": self.phase, "loss": loss, "seconds": round(time.time() - t0, 1)}
            row.update(self.validate())
            score = float(np.mean([v for k, v in row.items() if k.endswith("_mean")])) if self.val else -loss
            self.save(score)
            new = not log.exists()
            with log.open("a", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(row))
                if new:
                    w.writeheader()
                w.writerow(row)
            print(json.dumps(row))


def parse_args(argv=None) -> Config:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="JSON file with Config fields")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one field (JSON value)")
    args = ap.parse_args(argv)
    values = json.loads(Path(args.config).read_text()) if args.config else {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        if k not in Config.__dataclass_fields__:
            ap.error(f"--set {k}: no such field (fields: {', '.join(Config.__dataclass_fields__)})")
        try:
            values[k] = json.loads(v)
        except json.JSONDecodeError:
            values[k] = v
    unknown = set(values) - set(Config.__dataclass_fields__)
    if unknown:
        ap.error(f"unknown config fields: {sorted(unknown)}")
    cfg = Config(**values)
    if not cfg.mrta:
        cfg.mrta = str(REPO / "target" / "release" / "mrta")
    return cfg


def main(argv=None) -> None:
    Trainer(parse_args(argv)).fit()


if __name__ == "__main__":
    main()
