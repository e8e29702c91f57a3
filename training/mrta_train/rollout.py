"""Episodes of a model in the torch environment: the choice function that runs it, greedy or
sampled, and the greedy evaluation the trainer, the rollout baseline and `evaluate` share."""

from __future__ import annotations

import torch

from .data import Batch
from .env import Env, rollout
from .features import build


def policy_choice(model, greedy: bool, generator: torch.Generator | None = None, store: list | None = None):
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
            store.append((f.select(live), a[live], live))
        return a

    return choose


@torch.no_grad()
def evaluate(model, batch: Batch, chunk: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Greedy success rate and reward per instance (`model` is an E2AN or an exported OnnxModel)."""
    model.eval()
    rates, rewards = [], []
    for i in range(0, batch.shape[0], chunk):
        env = rollout(Env(batch.index(slice(i, i + chunk))), policy_choice(model, greedy=True))
        rates.append(env.success_rate())
        rewards.append(env.reward())
    return torch.cat(rates), torch.cat(rewards)
