"""Search distillation by DAgger: the model learns to decide as the project's own search does.

    mrta-dagger --config training/configs/cpu-scarce.json [--set key=value ...]

Each round draws `dagger_instances` fresh instances (a table and a fleet size of the config
each batch). The first rounds' states are the teacher's own episodes (behaviour cloning). From
round `dagger_student_from` on, the model plays them greedily and `mrta label` asks the teacher
(`teacher`, any policy of `mrta eval`, e.g. `plan:improve_ms=5`) what it would do in every
state the model reached. Each round's labelled episodes are kept as shards (OUT/shards/: the
instances, the episodes and the labels; no features, the replay rebuilds them), and the model
is trained with cross-entropy on the round's shards and `dagger_replay` older ones,
`dagger_epochs` passes. With `distill` (a trained model's checkpoint), the model learns that
model's soft choices in the same states instead: a smaller, faster student of it, which from
`dagger_student_from` on learns them in the states its own episodes reach (no `mrta label`:
the teacher model answers in any state). A killed run
resumes at its last round: a shard already written is not labelled again.

Writes OUT/config.json, OUT/log.csv (a row per round), OUT/last.pt and OUT/best.pt, as
`mrta-train` does, so `mrta-export` reads them alike.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .config import parse_args
from .data import Batch
from .env import Env, rollout
from .export import load_weights
from .paths import repo_path
from .rollout import policy_choice
from .teacher import follow_labels, plans_of, teacher_plans, teacher_states
from .train import Trainer


class Dagger(Trainer):
    """The trainer's model, tables, checkpoints and validation; rounds instead of epochs."""

    def __init__(self, cfg):
        super().__init__(cfg)
        self.distiller = load_weights(repo_path(cfg.distill)).to(self.device) if cfg.distill else None

    @torch.no_grad()
    def logits(self, model, f) -> torch.Tensor:
        """`model`'s logits in the states `f`, in chunks of 4,096 states."""
        model.eval()
        parts = [f.select(slice(i, i + 4096)) for i in range(0, len(f.robot), 4096)]
        return torch.cat([model(p.robot_x, p.task_x, p.edge_x, p.edge_mask, p.action_mask, p.robot) for p in parts])

    def shard_files(self, round_: int) -> list[Path]:
        chunks = math.ceil(self.cfg.dagger_instances / self.cfg.batch)
        return [self.out / "shards" / f"round{round_:02d}-{c:02d}.pt" for c in range(chunks)]

    @torch.no_grad()
    def label(self, round_: int) -> None:
        """This round's shards: episodes (the teacher's before round `dagger_student_from`, else
        the model's) and labels."""
        cfg = self.cfg
        for c, path in enumerate(tqdm(self.shard_files(round_), desc=f"round {round_} labels", leave=False)):
            if path.exists():
                continue
            # each shard's instances from a seed of its own: a resumed run draws what it would have
            batch, map_file = self.sample_on(cfg.batch, np.random.default_rng([cfg.seed, round_, c]))
            if round_ < cfg.dagger_student_from:
                plans, labels = teacher_plans(batch, map_file, cfg.mrta, cfg.teacher, cfg.tie_teacher), None
            else:
                self.model.eval()
                env = rollout(Env(batch), policy_choice(self.model, greedy=True))
                plans = plans_of(env)
                # a distilled student's targets come from its teacher model in any state: no labels
                labels = None if self.distiller else follow_labels(batch, plans, map_file, cfg.mrta, cfg.teacher)
            path.parent.mkdir(parents=True, exist_ok=True)
            shard = {"batch": {f.name: getattr(batch, f.name).cpu() for f in fields(Batch)}}
            shard.update(plans=plans, labels=labels)
            torch.save(shard, path.with_suffix(".tmp"))
            path.with_suffix(".tmp").replace(path)

    def train_on_shards(self, round_: int) -> tuple[float, int, float]:
        """`dagger_epochs` passes over the round's shards and `dagger_replay` older ones drawn at
        random, their minibatches interleaved (`Trainer.imitate`): the mean loss, the states of
        a pass, and the share of the round's own states where the model picked the label (with
        `distill`, the teacher model's first choice) before it trained on them: how far its
        choices are from the teacher's."""
        new = self.shard_files(round_)
        older = [p for r in range(round_) for p in self.shard_files(r)]
        picks = torch.randperm(len(older), generator=self.gen)[: self.cfg.dagger_replay].tolist()
        parts, hits, total = [], 0, 0
        for path in tqdm(new + [older[i] for i in picks], desc=f"round {round_} states", leave=False):
            shard = torch.load(path, weights_only=False)
            batch = Batch(**shard["batch"]).to(device=self.device)
            feats, targets, _ = teacher_states(batch, shard["plans"], shard["labels"], skip_late=self.cfg.skip_late)
            if self.distiller is not None:
                targets = torch.softmax(self.logits(self.distiller, feats), -1)
            if path in new:
                want = targets.argmax(-1) if targets.dim() > 1 else targets
                hits += int((self.logits(self.model, feats).argmax(-1) == want).sum())
                total += len(want)
            parts.append((feats, targets))
        losses = []
        for _ in range(self.cfg.dagger_epochs):
            losses += self.imitate(parts)
        return float(np.mean(losses)), sum(len(t) for _, t in parts), hits / max(total, 1)

    def fit(self) -> None:
        cfg = self.cfg
        self.phase = "dagger"
        (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        while self.epoch < cfg.dagger_iterations:
            if (time.time() - self.start) / 60 > cfg.budget_minutes:
                print(f"time budget of {cfg.budget_minutes} minutes reached at round {self.epoch}")
                break
            t0 = time.time()
            self.label(self.epoch)
            labelled = time.time() - t0
            loss, states, agreement = self.train_on_shards(self.epoch)
            self.epoch += 1
            row = {"epoch": self.epoch, "phase": "dagger", "loss": loss, "states": states}
            row.update(agreement=round(agreement, 4), label_seconds=round(labelled, 1))
            row.update(seconds=round(time.time() - t0, 1))
            self.record(row)


def main(argv=None) -> None:
    Dagger(parse_args(argv, description=__doc__)).fit()


if __name__ == "__main__":
    main()
