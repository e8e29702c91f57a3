"""The trainer's configuration: a JSON file of `Config` fields (training/configs/), each field
overridable on the command line with `--set key=value`. The trainer saves it beside every run."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

from .paths import RELEASE_BIN


@dataclass
class Config:
    # written by `mrta maps distances`; with several, each batch is drawn on one of them at random
    table: str | list[str] = "data/maze-128-128-10@100"
    val: list[str] = field(default_factory=list)  # folders written by `mrta scenario gen`
    preset: str = "basic"  # the instance preset the trainer samples: basic or payload
    out: str = "training/runs/cpu-basic"
    robots: list[int] = field(default_factory=lambda: [7])  # a batch draws one of these counts
    # the share of batches whose tasks get `robots` lists (each task with probability
    # allowed_share, 1 to allowed_max robots), as `mrta scenario gen --allowed-share` draws them
    constrained_batches: float = 0.0
    allowed_share: float = 0.3
    allowed_max: int = 3
    tasks: int | list[int] = 100  # with a list, a batch draws one of these counts (after its robots)
    batch: int = 128
    hidden: int = 128
    heads: int = 8
    layers: int = 2
    edge_dim: int = 32
    encoder: str = "e2hgat"
    decoder: str = "attention"
    teacher: str = "bigmrta"  # imitation teacher: a policy of `mrta eval`, or "none"
    # a second teacher whose episode replaces `teacher`'s where it finishes as many tasks
    # (e.g. bigmrta beside a search: the search's labels only where the search gains)
    tie_teacher: str = ""
    imitation_epochs: int = 0
    imitation_instances: int = 1024  # per epoch
    imitation_lr: float = 1e-3
    minibatch: int = 1024  # states per imitation step
    init: str = ""  # a checkpoint (.pt) whose weights the model starts from
    dagger_iterations: int = 0  # DAgger (mrta-dagger): rounds of labelled student episodes
    dagger_instances: int = 256  # new instances per round
    dagger_student_from: int = 1  # the first round whose episodes are the model's (before it: the teacher's)
    dagger_epochs: int = 1  # passes after each round over its states and `dagger_replay` older shards
    # a checkpoint (.pt) whose decisions mrta-dagger's model learns instead of the shards' labels:
    # its soft choices in the same states (distillation into a smaller student)
    distill: str = ""
    # leave out states where the teacher's task will be late while another could be on time
    skip_late: bool = False
    dagger_replay: int = 2  # older shards (of 128-instance batches) drawn at random into each round's passes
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


def parse_args(argv=None, description: str | None = None) -> Config:
    """`--config FILE` and any `--set key=value` (the value as JSON, else as a string)."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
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
        cfg.mrta = str(RELEASE_BIN)
    return cfg
