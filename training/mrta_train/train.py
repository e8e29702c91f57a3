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

import csv
import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .baseline import RolloutBaseline
from .config import Config, parse_args
from .data import Batch, DistanceTable, load_instances, restrict, sample_basic, sample_payload
from .env import Env, rollout
from .export import git_commit
from .features import EDGE_FEATURES, SPEC_VERSION, robot_feature_count, task_feature_count
from .instances import instance_files
from .model import E2AN
from .paths import repo_path
from .presets import preset
from .rollout import evaluate, policy_choice
from .teacher import teacher_plans, teacher_states

SAMPLERS = {"basic": sample_basic, "payload": sample_payload}


class Trainer:
    def __init__(self, cfg: Config):
        self.cfg = cfg
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        tables = [cfg.table] if isinstance(cfg.table, str) else list(cfg.table)
        self.tables = [DistanceTable(repo_path(t)) for t in tables]
        self.maps = [repo_path(t) / "map.map" for t in tables]
        self.table = self.tables[0]  # the validation sets' distances where their files have none
        self.out = repo_path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        if cfg.preset not in SAMPLERS:
            raise ValueError(f"preset {cfg.preset!r}: expected one of {sorted(SAMPLERS)}")
        self.payload_types = preset(cfg.preset).payload_types
        self.model = E2AN(
            robot_feature_count(self.payload_types),
            task_feature_count(self.payload_types),
            EDGE_FEATURES,
            hidden=cfg.hidden,
            heads=cfg.heads,
            layers=cfg.layers,
            edge_dim=cfg.edge_dim,
            encoder=cfg.encoder,
            decoder=cfg.decoder,
        )
        self.device = torch.device(cfg.device)
        self.model.to(self.device)
        self.val = [
            (Path(v).name, load_instances(instance_files(repo_path(v)), self.table).to(device=self.device))
            for v in cfg.val
        ]
        self.epoch, self.best, self.phase = 0, -1.0, "imitation"
        self.baseline: RolloutBaseline | None = None  # from the first REINFORCE epoch on
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.imitation_lr)
        self.start = time.time()
        if (self.out / "last.pt").exists():
            self.load(self.out / "last.pt")
        elif cfg.init:
            init = torch.load(repo_path(cfg.init), map_location=self.device, weights_only=False)
            self.model.load_state_dict(init["model"])
            print(f"weights from {cfg.init}")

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
            self.start_reinforce()
            if ck["baseline"] is not None:
                self.baseline.load_state_dict(ck["baseline"])
        self.opt.load_state_dict(ck["opt"])
        self.rng.bit_generator.state = ck["rng"]
        self.gen.set_state(ck["gen"])
        print(f"resumed from {path}: epoch {self.epoch}, phase {self.phase}, best {self.best:.4f}")

    def save(self, val_success: float) -> None:
        # the best so far goes into last.pt too, so a resumed run compares against it
        better = val_success > self.best
        self.best = max(self.best, val_success)
        ck = self.state()
        ck["card"] = self.card(val_success)  # either may be exported
        torch.save(ck, self.out / "last.pt.tmp")
        (self.out / "last.pt.tmp").replace(self.out / "last.pt")
        if better:
            torch.save(ck, self.out / "best.pt")

    def card(self, val_success: float) -> dict:
        return {
            "feature_spec_version": SPEC_VERSION,
            "payload_types": self.payload_types,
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
        return self.sample_on(n, rng)[0]

    def sample_on(self, n: int, rng: np.random.Generator | None = None) -> tuple[Batch, Path]:
        """`sample`, and the map file of the table the batch was drawn on; one robot count and one
        task count for the batch; `constrained_batches` of them with `robots` lists."""
        rng = self.rng if rng is None else rng
        robots = int(rng.choice(self.cfg.robots))
        k = int(rng.integers(len(self.tables))) if len(self.tables) > 1 else 0
        tasks = self.cfg.tasks if isinstance(self.cfg.tasks, int) else int(rng.choice(self.cfg.tasks))
        batch = SAMPLERS[self.cfg.preset](self.tables[k], n, robots, tasks, rng)
        if self.cfg.constrained_batches and rng.random() < self.cfg.constrained_batches:
            batch = restrict(batch, self.cfg.allowed_share, self.cfg.allowed_max, rng)
        return batch.to(device=self.device), self.maps[k]

    def start_reinforce(self) -> None:
        """The REINFORCE phase's optimiser, and its rollout baseline from the current model."""
        self.phase = "reinforce"
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.cfg.lr)
        self.baseline = RolloutBaseline(self.model, self.sample, self.cfg.baseline_instances, self.cfg.seed)

    def imitation_epoch(self) -> float:
        cfg, losses = self.cfg, []
        chunks = math.ceil(cfg.imitation_instances / cfg.batch)
        for _ in tqdm(range(chunks), desc=f"epoch {self.epoch} imitation", leave=False):
            batch, map_file = self.sample_on(cfg.batch)
            feats, actions, _ = teacher_states(
                batch, teacher_plans(batch, map_file, cfg.mrta, cfg.teacher, cfg.tie_teacher)
            )
            losses += self.imitate([(feats, actions)])
        return float(np.mean(losses))

    def imitate(self, parts: list[tuple]) -> list[float]:
        """One pass of cross-entropy steps over the states, in random minibatches: the losses.
        `parts` are (features, targets) of states of one fleet size each; their minibatches
        alternate, so that no stretch of steps sees one size only (a model trained on one size
        last decides worse on the others). Targets are task indices, or [N, T] probabilities (a
        teacher model's soft choices)."""
        cfg, model, losses = self.cfg, self.model, []
        model.train()
        orders = [torch.randperm(len(targets), generator=self.gen) for _, targets in parts]
        # each part's minibatches spread evenly over the pass, the parts interleaved
        steps = [(i / len(o), p, i) for p, o in enumerate(orders) for i in range(0, len(o), cfg.minibatch)]
        for _, p, i in sorted(steps):
            feats, actions = parts[p]
            idx = orders[p][i : i + cfg.minibatch].to(self.device)
            f = feats.select(idx)
            logits = model(f.robot_x, f.task_x, f.edge_x, f.edge_mask, f.action_mask, f.robot)
            if actions.is_floating_point():
                # masked tasks have logit -inf and probability 0: their terms are left out
                logp = torch.log_softmax(logits, -1).masked_fill(~f.action_mask, 0.0)
                loss = -(actions[idx] * logp).sum(-1).mean()
            else:
                loss = torch.nn.functional.cross_entropy(logits, actions[idx])
            self.opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            self.opt.step()
            losses.append(loss.item())
        return losses

    def reinforce_epoch(self) -> float:
        cfg, model = self.cfg, self.model
        losses = []
        chunks = math.ceil(cfg.reinforce_instances / cfg.batch)
        for _ in tqdm(range(chunks), desc=f"epoch {self.epoch} reinforce", leave=False):
            batch = self.sample(cfg.batch).to(torch.float64)
            model.eval()
            store: list = []
            with torch.no_grad():
                env = rollout(Env(batch), policy_choice(model, greedy=False, generator=self.gen, store=store))
            adv = (env.reward() - self.baseline.rewards(batch)).float()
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
        p = self.baseline.challenge(model, self.epoch)
        if p is not None:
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

    # -------------------------------------------------------- the loop

    def fit(self) -> None:
        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        total = cfg.imitation_epochs + cfg.reinforce_epochs
        while self.epoch < total:
            if (time.time() - self.start) / 60 > cfg.budget_minutes:
                print(f"time budget of {cfg.budget_minutes} minutes reached at epoch {self.epoch}")
                break
            if self.epoch >= cfg.imitation_epochs and self.phase != "reinforce":
                self.start_reinforce()  # the rollout baseline starts from the warm start
            t0 = time.time()
            loss = self.imitation_epoch() if self.phase == "imitation" else self.reinforce_epoch()
            self.epoch += 1
            row = {"epoch": self.epoch, "phase": self.phase, "loss": loss, "seconds": round(time.time() - t0, 1)}
            self.record(row)

    def record(self, row: dict) -> None:
        """Validates, checkpoints (best by the validation sets' mean success, else by the
        loss) and logs the epoch's `row`, which has its `loss`."""
        row.update(self.validate())
        score = float(np.mean([v for k, v in row.items() if k.endswith("_mean")])) if self.val else -row["loss"]
        self.save(score)
        log = self.out / "log.csv"
        new = not log.exists()
        with log.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        print(json.dumps(row))


def main(argv=None) -> None:
    Trainer(parse_args(argv, description=__doc__)).fit()


if __name__ == "__main__":
    main()
