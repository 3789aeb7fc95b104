"""The GRU-based VAE over two-step robot windows (the paper's Generative Models section).

Input and output are raw robot features `[cos q1..q7, sin q1..q7]` for two time steps 100 ms apart, shape
(B, 2, 14). The module standardises them itself with the training set's per-feature mean and std, stored as
buffers, so a checkpoint carries everything needed to rebuild it and callers never see scaled values.

Encoder: 2-layer GRU (14 -> 28) -> last layer's final hidden state -> Linear heads for mu and log-variance (10).
Decoder: z repeated for both steps -> 2-layer GRU (10 -> 28) -> Linear (28 -> 14) per step.

The decoder is causal and starts from h0 = 0, so step 0 of the decoded window depends on one GRU cell step per
layer only: that is the step the teleoperation uses as the command (app.learning.fast_inference).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class VAEConfig:
    features: int = 14  # 7 joints as (cos, sin)
    steps: int = 2  # time steps per window (current, +100 ms)
    hidden: int = 28  # GRU width (paper)
    latent: int = 10  # latent size (paper)
    layers: int = 2  # GRU layers in the encoder and in the decoder (paper)

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


class GRUVAE(nn.Module):
    def __init__(self, config: VAEConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = nn.GRU(c.features, c.hidden, num_layers=c.layers, batch_first=True)
        self.to_mu = nn.Linear(c.hidden, c.latent)
        self.to_logvar = nn.Linear(c.hidden, c.latent)
        self.decoder = nn.GRU(c.latent, c.hidden, num_layers=c.layers, batch_first=True)
        self.to_features = nn.Linear(c.hidden, c.features)
        # Feature standardisation (set from the training windows by `set_feature_stats`).
        self.register_buffer("feature_mean", torch.zeros(c.features))
        self.register_buffer("feature_std", torch.ones(c.features))

    @torch.no_grad()
    def set_feature_stats(self, windows: torch.Tensor) -> None:
        """Per-feature mean/std over all windows and steps (B, T, 14); a floor keeps a constant feature finite."""
        flat = windows.reshape(-1, self.config.features).double()
        self.feature_mean.copy_(flat.mean(0).float())
        self.feature_std.copy_(flat.std(0).clamp_min(1e-3).float())

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, 14) raw features -> (mu, logvar), each (B, latent)."""
        xs = (x - self.feature_mean) / self.feature_std  # (B, T, 14)
        _, h_n = self.encoder(xs)  # h_n: (layers, B, hidden)
        h = h_n[-1]  # (B, hidden): last layer after the last step
        return self.to_mu(h), self.to_logvar(h)

    def decode_scaled(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, T, 14) standardised features (what the loss compares)."""
        zs = z.unsqueeze(1).expand(-1, self.config.steps, -1)  # (B, T, latent): z repeated per step
        out, _ = self.decoder(zs)  # (B, T, hidden), h0 = 0
        return self.to_features(out)  # (B, T, 14)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, T, 14) raw cos/sin features."""
        return self.decode_scaled(z) * self.feature_std + self.feature_mean

    def reparameterise(self, mu: torch.Tensor, logvar: torch.Tensor,
                       generator: torch.Generator | None = None) -> torch.Tensor:
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return mu + eps * torch.exp(0.5 * logvar)

    def forward(self, x: torch.Tensor, *, sample: bool | None = None,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, T, 14) -> (x_hat raw (B, T, 14), mu, logvar). Samples z in training mode, uses mu in eval mode."""
        mu, logvar = self.encode(x)
        sample = self.training if sample is None else sample
        z = self.reparameterise(mu, logvar, generator) if sample else mu
        return self.decode(z), mu, logvar


def kl_per_dim(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(q(z|x) || N(0, I)) per sample and latent dimension, (B, latent) (paper's equation, unsummed)."""
    return -0.5 * (1 + logvar - mu.pow(2) - logvar.exp())


def angular_error(x_hat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Absolute joint-angle error (rad) between decoded and true features, (B, T, 7).

    atan2 of the decoded (sin, cos) is what the robot receives, so this is the error the targets are stated in.
    Computed as atan2 of the sine and cosine of the difference, so it needs no wrapping and is differentiable
    wherever the decoded pair is not at the origin.
    """
    n = x.shape[-1] // 2
    c, s = x[..., :n], x[..., n:]
    ch, sh = x_hat[..., :n], x_hat[..., n:]
    # rotate the decoded vector by -q: (cos d, sin d) * |x_hat|, d = decoded angle - true angle
    cos_d = ch * c + sh * s
    sin_d = sh * c - ch * s
    return torch.atan2(sin_d, cos_d).abs()


def features_to_angles(x: torch.Tensor) -> torch.Tensor:
    """(..., 14) cos/sin -> (..., 7) rad via atan2."""
    n = x.shape[-1] // 2
    return torch.atan2(x[..., n:], x[..., :n])


def scaled_mae(model: GRUVAE, x_hat_scaled: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """MAE in standardised feature units (the paper's reconstruction loss, on scaled features)."""
    xs = (x - model.feature_mean) / model.feature_std
    return F.l1_loss(x_hat_scaled, xs)


@torch.no_grad()
def encode_means(vae: GRUVAE, windows: np.ndarray, batch: int = 65536) -> np.ndarray:
    """Latent means of robot windows under `vae`'s encoder, (N, latent) float32."""
    vae.eval()
    x = torch.as_tensor(np.asarray(windows, dtype=np.float32))
    return torch.cat([vae.encode(x[i:i + batch])[0] for i in range(0, len(x), batch)]).numpy()
