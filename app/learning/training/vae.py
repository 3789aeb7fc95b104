"""Training the GRU-VAE on robot windows (`train_vae`) and measuring its reconstruction (`vae_joint_mae_deg`).

Fast default schedules (minutes on 2 CPU cores) are what `embody train ...` uses; `VAETraining.paper` is the
paper's (1,500 epochs at batch 1,024,000, Adam 1e-4).

Loss (why it differs from the paper's formula taken literally: docs/learning.md, with the measurements):
    recon = recon_weight * sum_t w_t * ( MAE of the standardised features
                                         + angular_weight * mean |joint angle error| (rad) )   at step t
    loss  = recon + beta(step) * KL averaged over latent dimensions and batch
beta follows the cyclical sigmoid schedule (4 cycles, max 0.1). KL summed over dimensions with raw-feature MAE
collapsed the posterior in the issue's trial; recon_weight 10 keeps the small-range joints (J2, J4) encoded;
the angular term states the error in the unit of the targets; w = (1.5, 0.5) spends the 10 latent dimensions
on the command step 0 first (a window has 14 degrees of freedom).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from app.learning.annealing import Constant, CyclicalSigmoid
from app.learning.training.loop import Report, ShouldStop, distributed, optimise, torch_device
from app.learning.vae import GRUVAE, VAEConfig, angular_error, kl_per_dim


@dataclass(frozen=True)
class VAETraining:
    """How the VAE is trained; the defaults are the fast schedule (its training time: the training benchmark)."""

    steps: int = 8000
    batch: int = 1024
    lr: float = 3e-3
    lr_min: float = 3e-5  # cosine decay target
    warmup: int = 200
    max_beta: float = 0.1
    cycles: int = 4
    anneal: bool = True
    angular_weight: float = 1.0
    feature_weight: float = 1.0  # weight of the feature MAE inside the reconstruction term
    raw_features: bool = False  # feature MAE on raw cos/sin instead of standardised features
    step_weights: tuple[float, float] = (1.5, 0.5)  # per time step of the window (step 0 is the command)
    recon_weight: float = 10.0  # reconstruction scale relative to beta * KL (see the module docstring)
    eval_every: int = 500

    @classmethod
    def paper(cls, n_windows: int) -> VAETraining:
        """1,500 epochs at batch 1,024,000 (capped at the dataset size), Adam 1e-4, no LR decay."""
        batch = min(1_024_000, n_windows)
        return cls(steps=1500 * max(1, math.ceil(n_windows / batch)), batch=batch, lr=1e-4, lr_min=1e-4, warmup=0)


def _as_windows_split(dataset: Any) -> tuple[np.ndarray, np.ndarray]:
    """(windows (N, 2, 14) float32, split (N,) uint8) from a RobotDataset, a mapping or a (windows, split) pair."""
    if isinstance(dataset, tuple):
        windows, split = dataset
    elif isinstance(dataset, dict):
        windows, split = dataset["windows"], dataset.get("split")
    else:
        windows, split = dataset.windows, getattr(dataset, "split", None)
    windows = np.asarray(windows, dtype=np.float32)
    split = np.zeros(len(windows), np.uint8) if split is None else np.asarray(split, dtype=np.uint8)
    if windows.ndim != 3 or windows.shape[2] != 14:
        raise ValueError(f"robot windows must be (N, T, 14), got {windows.shape}")
    return windows, split


def vae_joint_mae_deg(vae: GRUVAE, windows: np.ndarray | torch.Tensor, *, step: int | None = None,
                      batch: int = 65536) -> np.ndarray:
    """Per-joint mean |error| in degrees of reconstructing windows through mu (no sampling), (7,).

    `step=None` averages both time steps of the window; `step=0` is the command step only.
    """
    x_all = torch.as_tensor(np.asarray(windows, dtype=np.float32))
    total = torch.zeros(x_all.shape[-1] // 2, dtype=torch.float64)
    count = 0
    vae.eval()
    with torch.no_grad():
        for i in range(0, len(x_all), batch):
            x = x_all[i:i + batch]
            x_hat, _, _ = vae(x, sample=False)
            err = angular_error(x_hat, x)  # (B, T, 7) rad
            if step is not None:
                err = err[:, step:step + 1]
            total += err.double().sum((0, 1))
            count += err.shape[0] * err.shape[1]
    return np.rad2deg((total / max(1, count)).numpy())


def train_vae(dataset: Any, config: VAEConfig | None = None, steps: int | None = None, batch: int | None = None,
              seed: int = 0, *, training: VAETraining | None = None, init: GRUVAE | None = None,
              progress: bool = True, report: Report | None = None, should_stop: ShouldStop | None = None,
              progress_span: tuple[float, float] = (0.0, 1.0),
              device: str = "cpu") -> tuple[GRUVAE, dict[str, Any]]:
    """Train (or fine-tune `init`) the GRU-VAE on the train split; returns (model on the CPU, info with
    history and test metrics). `device` ("cpu", "cuda", "cuda:1") is where the optimisation runs."""
    dev = torch_device(device)
    torch.manual_seed(seed)
    windows, split = _as_windows_split(dataset)
    t = training or VAETraining()
    t = replace(t, **({"steps": steps} if steps else {}), **({"batch": batch} if batch else {}))
    train_x = torch.from_numpy(windows[split == 0]).to(dev)
    val_x = torch.from_numpy(windows[split == 1][:20000]).to(dev)
    if len(train_x) == 0:
        raise ValueError("the robot dataset has no training windows (split == 0)")
    vae = init if init is not None else GRUVAE(config or VAEConfig())
    if init is None:
        vae.set_feature_stats(train_x.cpu())
    vae.to(dev)
    beta_of = CyclicalSigmoid(t.steps, t.cycles, t.max_beta) if t.anneal else Constant(t.max_beta)
    noise = torch.Generator(device=dev).manual_seed(seed + 7)
    step_w = torch.tensor(t.step_weights, dtype=torch.float32, device=dev)
    step_w = step_w * len(step_w) / step_w.sum()  # mean 1, so the weights only shift emphasis

    def loss_fn(net: nn.Module, idx: torch.Tensor, step: int) -> tuple[torch.Tensor, dict[str, float]]:
        x = train_x[idx]  # (B, 2, 14)
        x_hat, mu, logvar = net(x, sample=True, generator=noise)
        xs_hat = (x_hat - vae.feature_mean) / vae.feature_std
        xs = (x - vae.feature_mean) / vae.feature_std
        w = step_w[:, None]  # (T, 1): weight of each time step
        feat_err = (x_hat - x).abs() if t.raw_features else (xs_hat - xs).abs()
        recon = t.recon_weight * (t.feature_weight * (feat_err * w).mean()
                                  + t.angular_weight * (angular_error(x_hat, x) * w).mean())
        kl = kl_per_dim(mu, logvar).mean()
        beta = beta_of(step)
        return recon + beta * kl, {"recon": recon.item(), "kl": kl.item(), "beta": beta}

    def eval_fn() -> dict[str, float]:
        if len(val_x) == 0:
            return {}
        x_hat, mu, logvar = vae(val_x, sample=False)
        err = angular_error(x_hat, val_x)
        per_joint = np.rad2deg(err.mean((0, 1)).cpu().numpy())
        step0 = np.rad2deg(err[:, 0].mean(0).cpu().numpy())
        return {"val_loss": float(err.mean()), "val_mae_deg": float(per_joint.mean()),
                "val_worst_deg": float(per_joint.max()), "val_step0_mae_deg": float(step0.mean()),
                "val_step0_worst_deg": float(step0.max())}

    start = time.perf_counter()
    history = optimise(vae, n=len(train_x), steps=t.steps, batch=t.batch, lr=t.lr, lr_min=t.lr_min,
                       warmup=t.warmup, seed=seed, loss_fn=loss_fn, eval_fn=eval_fn, eval_every=t.eval_every,
                       desc="vae", progress=progress, report=report, should_stop=should_stop,
                       progress_span=progress_span)
    seconds = time.perf_counter() - start
    vae.to("cpu")
    info = {"seconds": seconds, "history": history, "schedule": asdict(t), "seed": seed, "device": str(dev),
            "threads": torch.get_num_threads(), "world": distributed().world}
    test = windows[split == 2]
    if len(test):
        per_joint = vae_joint_mae_deg(vae, test)
        info["test_joint_mae_deg"] = [round(float(v), 4) for v in per_joint]
        info["test_mae_deg"] = float(per_joint.mean())
        info["test_worst_deg"] = float(per_joint.max())
        info["test_step0_joint_mae_deg"] = [round(float(v), 4) for v in vae_joint_mae_deg(vae, test, step=0)]
    return vae, info
