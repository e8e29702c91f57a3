"""The greedy rollout baseline of REINFORCE (Kool et al., "Attention, learn to solve routing
problems!"): a frozen copy of the policy whose greedy reward on the same instances is the
baseline, replaced by the candidate (the policy in training) when the candidate is better."""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
import torch
from scipy import stats

from .data import Batch
from .env import Env, rollout
from .model import E2AN
from .rollout import evaluate, policy_choice


class RolloutBaseline:
    """After every epoch the candidate replaces the baseline when its mean greedy reward on a
    baseline set is higher with a one-sided paired t-test p < `alpha`. Each epoch draws its own
    set from `seed` and the epoch number, so a resumed run tests on the sets a straight run would."""

    def __init__(
        self,
        model: E2AN,
        sample: Callable[[int, np.random.Generator], Batch],
        instances: int,
        seed: int,
        alpha: float = 0.05,
    ):
        self.model = copy.deepcopy(model)
        self.sample, self.instances, self.seed, self.alpha = sample, instances, seed, alpha

    @torch.no_grad()
    def rewards(self, batch: Batch) -> torch.Tensor:
        """[B] the baseline's greedy reward per instance: what the policy's reward is compared to."""
        return rollout(Env(batch), policy_choice(self.model, greedy=True)).reward()

    def baseline_set(self, epoch: int) -> Batch:
        """The instances the candidate is tested on after `epoch` (0-based)."""
        return self.sample(self.instances, np.random.default_rng(self.seed + 1_000_003 * (epoch + 1)))

    def challenge(self, candidate: E2AN, epoch: int) -> float | None:
        """Tests `candidate` after `epoch`; returns the p-value when it replaced the baseline."""
        bset = self.baseline_set(epoch)
        _, cand = evaluate(candidate, bset)
        _, base = evaluate(self.model, bset)
        if cand.mean() > base.mean():
            p = stats.ttest_rel(cand.cpu().numpy(), base.cpu().numpy(), alternative="greater").pvalue
            if p < self.alpha:
                self.model.load_state_dict(candidate.state_dict())
                return float(p)
        return None

    # the checkpoint keeps the baseline model's state dict, nothing else
    def state_dict(self) -> dict:
        return self.model.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state)
