"""The latent mapper (operator angles -> VAE latent) and the direct baseline (operator angles -> robot values).

Both are the paper's feed-forward module: 24 inputs (the 12 operator angles as cos, sin; app.learning.features)
-> 32 -> 40 -> 20 -> outputs, SELU activations, dropout 0.5 after the second hidden layer. The mapper outputs the
10 latent means the VAE decoder turns into robot joints; the baseline outputs the robot's 14 cos/sin values of
the command step directly, which is the comparison the paper draws.

Inputs and outputs are standardised inside the module with buffers fitted on the training pairs (so the SELU
layers see roughly unit-variance values, which is what their self-normalising property assumes); callers pass
and receive raw values, and the fast path folds the scaling into the first and last layers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class MapperConfig:
    inputs: int = 24  # 12 operator angles as (cos, sin)
    hidden: tuple[int, ...] = (32, 40, 20)  # paper
    outputs: int = 10  # VAE latent size
    dropout: float = 0.5  # after the second hidden layer (paper)
    dropout_after: int = 2  # 1-based index of the hidden layer the dropout follows

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> MapperConfig:
        d = dict(d)
        d["hidden"] = tuple(d["hidden"])
        return cls(**d)


def baseline_config() -> MapperConfig:
    """The direct baseline: the mapper's network with the robot's 14 cos/sin values as outputs."""
    return MapperConfig(outputs=14)


class LatentMapper(nn.Module):
    def __init__(self, config: MapperConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        width = config.inputs
        for i, h in enumerate(config.hidden, start=1):
            layers += [nn.Linear(width, h), nn.SELU()]
            if i == config.dropout_after and config.dropout > 0:
                layers.append(nn.Dropout(config.dropout))
            width = h
        layers.append(nn.Linear(width, config.outputs))
        self.net = nn.Sequential(*layers)
        self.register_buffer("in_mean", torch.zeros(config.inputs))
        self.register_buffer("in_std", torch.ones(config.inputs))
        self.register_buffer("out_mean", torch.zeros(config.outputs))
        self.register_buffer("out_std", torch.ones(config.outputs))

    @torch.no_grad()
    def set_stats(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Fit the input/output standardisation on training pairs, (N, inputs) and (N, outputs)."""
        self.in_mean.copy_(inputs.double().mean(0).float())
        self.in_std.copy_(inputs.double().std(0).clamp_min(1e-3).float())
        self.out_mean.copy_(targets.double().mean(0).float())
        self.out_std.copy_(targets.double().std(0).clamp_min(1e-3).float())

    def linears(self) -> list[nn.Linear]:
        return [m for m in self.net if isinstance(m, nn.Linear)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 24) raw (cos, sin) features -> (B, outputs) raw targets."""
        y = self.net((x - self.in_mean) / self.in_std)  # (B, outputs), standardised
        return y * self.out_std + self.out_mean


class DirectBaseline(LatentMapper):
    """Operator features -> the robot's [cos q1..q7, sin q1..q7] of the command step, without the VAE."""

    def __init__(self, config: MapperConfig | None = None) -> None:
        super().__init__(config or baseline_config())
