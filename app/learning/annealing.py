"""The KL weight schedule: cyclical sigmoid annealing (Fu et al. 2019, the paper's Model Training section).

Training is split into `cycles` equal cycles. In each, beta rises along a sigmoid from ~0 to `max_beta` during the
first `ramp` fraction of the cycle and then holds at `max_beta`. Restarting from ~0 lets the decoder re-learn to
use the latent code every cycle, which is what keeps the KL term from vanishing (posterior collapse) and, per the
paper, gives latent features that each correlate with few joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CyclicalSigmoid:
    """beta(step) for a run of `total_steps` optimiser steps. Paper: 4 cycles, maximum 0.1."""

    total_steps: int
    cycles: int = 4
    max_beta: float = 0.1
    ramp: float = 0.5  # fraction of each cycle spent rising
    steepness: float = 12.0  # sigmoid spans [-steepness/2, +steepness/2] over the ramp

    def __call__(self, step: int) -> float:
        if self.total_steps <= 0 or self.cycles <= 0:
            return self.max_beta
        cycle_len = self.total_steps / self.cycles
        tau = (step % cycle_len) / cycle_len  # position in the cycle, [0, 1)
        if tau >= self.ramp:
            return self.max_beta
        x = self.steepness * (tau / self.ramp - 0.5)
        return self.max_beta / (1.0 + math.exp(-x))


@dataclass(frozen=True)
class Constant:
    """The no-annealing comparison (`--no-anneal`): beta fixed at `max_beta` from the first step."""

    max_beta: float = 0.1

    def __call__(self, step: int) -> float:
        return self.max_beta
