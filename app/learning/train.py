"""Training: the GRU-VAE on robot windows, the latent mapper and the direct baseline on operator pairs.

One optimisation loop (`_optimise`) serves all three. It runs unchanged in one process or under
`torchrun --nproc_per_node N` (DDP, gloo on CPU, NCCL on CUDA): when torchrun's environment is present the
process group is set up here, the model is wrapped in DistributedDataParallel (which broadcasts rank 0's initial
weights and averages gradients), each rank draws its own share of every batch from its own seeded generator,
and only rank 0 shows progress and writes files. Runs are reproducible from the seed (for a fixed world size).

Fast default schedules (minutes on 2 CPU cores) are what `embody train ...` uses; `--paper-schedule` restores
the paper's (VAE: 1,500 epochs at batch 1,024,000, Adam 1e-4; mapper: 500 epochs at batch 256, Adam 1e-3).

VAE loss (why it differs from the paper's formula taken literally: docs/learning.md, with the measurements):
    recon = recon_weight * sum_t w_t * ( MAE of the standardised features
                                         + angular_weight * mean |joint angle error| (rad) )   at step t
    loss  = recon + beta(step) * KL averaged over latent dimensions and batch
beta follows the cyclical sigmoid schedule (4 cycles, max 0.1). KL summed over dimensions with raw-feature MAE
collapsed the posterior in the issue's trial; recon_weight 10 keeps the small-range joints (J2, J4) encoded;
the angular term states the error in the unit of the targets; w = (1.5, 0.5) spends the 10 latent dimensions
on the command step 0 first (a window has 14 degrees of freedom).
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from app.core.paths import data_dir, models_dir
from app.learning import operator_dataset as od
from app.learning.annealing import Constant, CyclicalSigmoid
from app.learning.bundle import load_bundle, new_bundle, save_bundle
from app.learning.dataset_io import fingerprint, same_dataset
from app.learning.features import human_features
from app.learning.input_ranges import InputRanges
from app.learning.input_ranges import from_angles as ranges_from_angles
from app.learning.input_ranges import of_metadata as ranges_of_metadata
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig, baseline_config
from app.learning.robot_dataset import (
    default_path,
    generate_robot_dataset,
    load_robot_dataset,
    save_robot_dataset,
)
from app.learning.torch_kinematics import TorchToolPose
from app.learning.vae import GRUVAE, VAEConfig, angular_error, encode_means, features_to_angles, kl_per_dim
from app.operator.actions import ACTION_SETS, DEFAULT_ACTION_SET
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics

Report = Callable[[dict[str, Any]], None]
ShouldStop = Callable[[], bool]


class Cancelled(Exception):
    """Training stopped because `should_stop()` returned True."""


# ----------------------------------------------------------------------------------------------- schedules

@dataclass(frozen=True)
class VAETraining:
    """How the VAE is trained; the defaults are the fast schedule measured in bench/bench_training.py."""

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


#: Dropout of the trained mapper and baseline. The paper's 0.5 (the MapperConfig default) measured worse on the
#: profile-1 validation split: joint MAE through the decoder 5.39 deg at 0.5, 3.79 at 0.1, 3.85 at 0.0.
MAPPER_DROPOUT = 0.1


@dataclass(frozen=True)
class MapperLoss:
    """What the mapper minimises. `latent`: MAE against the encoder's latent means (the paper's loss). The other
    terms are measured through the frozen VAE decoder on the command step, where the robot is judged:
    `joint`, the mean |joint angle error| (rad) against the window's step 0; `tool`, the mean tool position
    error (units of 10 cm, so 1 cm weighs 0.1) through the torch forward kinematics; `approach`, the mean
    distance between the tool's true and decoded approach axes (unit vectors: about the angle between them,
    rad), the orientation the position does not show; `null_space`, the mean |error| of J5 - J7 (rad), the
    wrist spin the sum J5 + J7 does not show (inside `joint` it counts once among seven joints); `spin`, a
    smoothness prior on the null space: each training frame's shoulder and elbow angles (the motions whose
    sweeps must not spin the wrist) are moved by a random `SPIN_STEP_DEG`-sized step and the part of the
    decoded J5 and J7 changes that cancels in J5 + J7 is penalised (rad; app.learning.sweeps' spin measure),
    on the first `SPIN_BATCH` frames of each batch."""

    latent: float = 1.0
    joint: float = 0.0
    tool: float = 0.0
    null_space: float = 0.0
    approach: float = 0.0
    spin: float = 0.0

    @property
    def through_decoder(self) -> bool:
        return bool(self.joint or self.tool or self.null_space or self.approach or self.spin)


#: The paper's mapper loss: latent MAE alone.
PAPER_LOSS = MapperLoss()


@dataclass(frozen=True)
class MapperTraining:
    """Mapper / baseline schedule. Paper: 500 epochs at batch 256, Adam 1e-3 (`paper()`)."""

    epochs: int = 500  # the paper's 500 epochs: 60 measured 5.7 deg pipeline joint MAE on profile-1 test actions, 500 3.8
    batch: int = 256
    lr: float = 1e-3
    lr_min: float = 1e-4
    warmup: int = 0
    eval_every: int = 500

    @classmethod
    def paper(cls) -> MapperTraining:
        return cls(epochs=500, batch=256, lr=1e-3, lr_min=1e-3)


@dataclass(frozen=True)
class MapperMethod:
    """A named configuration of the mapper and the baseline: dropout, loss, schedule and the demonstrations
    (an `app.operator.actions.ACTION_SETS` name) they are trained on."""

    name: str
    dropout: float
    loss: MapperLoss
    actions: str
    training: MapperTraining


#: "paper": the paper's architecture (dropout 0.5), loss (latent MAE), data (the 86 actions) and schedule (500
#: epochs, Adam 1e-3). "default": what `embody train default` ships (why: docs/learning.md).
METHODS: dict[str, MapperMethod] = {
    "paper": MapperMethod("paper", 0.5, PAPER_LOSS, "paper", MapperTraining.paper()),
    "default": MapperMethod("default", MAPPER_DROPOUT, MapperLoss(joint=1.0, tool=1.0, approach=1.0, spin=5.0),
                            "extended", MapperTraining(epochs=120, batch=1024, lr=3e-3, lr_min=1e-4, warmup=50)),
}


def method_of(metadata: dict[str, Any]) -> MapperMethod:
    """The mapper method a bundle was trained with, from its metadata's `training.method` (written by `embody
    train` and by retraining jobs). A bundle without one predates the named methods: its mapper was trained on
    the latent MAE alone (the paper's loss), with the dropout its `mapper_config` records."""
    rec = (metadata.get("training") or {}).get("method")
    if not isinstance(rec, dict):
        dropout = float((metadata.get("mapper_config") or {}).get("dropout", MAPPER_DROPOUT))
        return MapperMethod("recorded-none", dropout, PAPER_LOSS, DEFAULT_ACTION_SET, MapperTraining())

    def known(cls: type, values: Any) -> dict[str, Any]:
        names = {f.name for f in fields(cls)}
        return {k: v for k, v in dict(values or {}).items() if k in names}

    return MapperMethod(str(rec.get("name", "recorded")), float(rec.get("dropout", MAPPER_DROPOUT)),
                        MapperLoss(**known(MapperLoss, rec.get("loss"))), str(rec.get("actions", DEFAULT_ACTION_SET)),
                        MapperTraining(**known(MapperTraining, rec.get("training"))))


# ----------------------------------------------------------------------------------------------- distributed

@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def distributed() -> Dist:
    """Join torchrun's process group when its environment is set (WORLD_SIZE > 1); otherwise one process."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        dist.init_process_group("gloo")  # gloo reduces CPU and CUDA tensors alike
    return Dist(dist.get_rank(), dist.get_world_size())


def _device(name: str) -> torch.device:
    """A torch device from `--device`; CUDA that is not there is a clear error, not a crash mid-run."""
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: CUDA is not available here (torch {torch.__version__}); use cpu")
    if dev.type == "cuda" and int(os.environ.get("WORLD_SIZE", "1")) > 1 and dev.index is None:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))  # one GPU per torchrun rank
    return dev


def _wrap(model: nn.Module, d: Dist) -> nn.Module:
    if d.world <= 1:
        return model
    from torch.nn.parallel import DistributedDataParallel

    param = next(model.parameters())
    return DistributedDataParallel(model, device_ids=[param.device.index] if param.is_cuda else None)


# ----------------------------------------------------------------------------------------------- the loop

def _lr_lambda(steps: int, warmup: int, lr: float, lr_min: float) -> Callable[[int], float]:
    def f(step: int) -> float:
        if warmup and step < warmup:
            return (step + 1) / warmup
        p = min(1.0, (step - warmup) / max(1, steps - warmup))
        return (lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * p))) / lr
    return f


def _optimise(model: nn.Module, *, n: int, steps: int, batch: int, lr: float, lr_min: float, warmup: int,
              seed: int, loss_fn: Callable[[nn.Module, torch.Tensor, int], tuple[torch.Tensor, dict[str, float]]],
              eval_fn: Callable[[], dict[str, float]] | None, eval_every: int, desc: str,
              progress: bool, report: Report | None, should_stop: ShouldStop | None,
              progress_span: tuple[float, float] = (0.0, 1.0),
              weights: torch.Tensor | None = None) -> list[dict[str, float]]:
    """Adam with warm-up + cosine decay for `steps` steps of `batch` samples drawn from `n` (epoch shuffles),
    or, given `weights` (n,), drawn with replacement in proportion to them.

    Returns the history: one row per evaluation with step, loss (mean since the last row) and the eval metrics.
    """
    from tqdm import tqdm

    d = distributed()
    net = _wrap(model, d)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(steps, warmup, lr, lr_min))
    gen = torch.Generator().manual_seed(seed * 1009 + d.rank)
    per_rank = max(1, batch // d.world)
    order = torch.randperm(n, generator=gen)
    cursor = 0
    history: list[dict[str, float]] = []
    running, count = 0.0, 0
    bar = tqdm(total=steps, desc=desc, disable=not (progress and d.main), dynamic_ncols=True, leave=False)
    model.train()
    started = time.perf_counter()
    for step in range(steps):
        if should_stop is not None and should_stop():
            bar.close()
            raise Cancelled(f"{desc}: stopped at step {step} of {steps}")
        if weights is not None:
            idx = torch.multinomial(weights, per_rank, replacement=True, generator=gen)
        else:
            if cursor + per_rank > n:
                order, cursor = torch.randperm(n, generator=gen), 0
            idx = order[cursor:cursor + per_rank] if per_rank <= n else torch.randint(n, (per_rank,), generator=gen)
            cursor += per_rank
        loss, logs = loss_fn(net, idx, step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running += loss.item()
        count += 1
        last = step == steps - 1
        if (step + 1) % eval_every == 0 or last:
            row = {"step": step + 1, "seconds": time.perf_counter() - started, "loss": running / count, **logs}
            running, count = 0.0, 0
            if eval_fn is not None:
                model.eval()
                with torch.no_grad():
                    row.update(eval_fn())
                model.train()
            history.append(row)
            bar.set_postfix({k: f"{v:.4g}" for k, v in row.items() if k in ("loss", "val_loss", "val_mae_deg")})
            if report is not None and d.main:
                a, b = progress_span
                report({"progress": a + (b - a) * (step + 1) / steps, "step": step + 1, "loss": row["loss"],
                        "val_loss": row.get("val_loss")})
        bar.update(1)
    bar.close()
    model.eval()
    return history


# ----------------------------------------------------------------------------------------------- VAE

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
    dev = _device(device)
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
    history = _optimise(vae, n=len(train_x), steps=t.steps, batch=t.batch, lr=t.lr, lr_min=t.lr_min,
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


# ----------------------------------------------------------------------------------------------- pairs

@dataclass
class PairArrays:
    """Operator pairs as the trainers use them: angles (N, 12) deg, windows (N, 2, 14), latent, split."""

    angles: np.ndarray
    windows: np.ndarray
    latent: np.ndarray | None = None
    split: np.ndarray | None = None
    hashes: list[str] = field(default_factory=list)
    #: (N,) relative chance of each pair being drawn into a training batch (None: every pair alike); the mapper
    #: trainer uses the train split's entries (a retraining job's `recording_fraction`).
    weight: np.ndarray | None = None


def as_pairs(pairs: Any) -> PairArrays:
    """Accept an OperatorDataset, a PairArrays, a mapping or an (angles, windows) tuple."""
    if isinstance(pairs, PairArrays):
        return pairs
    if isinstance(pairs, tuple):
        angles, windows = pairs[:2]
        latent = split = None
    else:
        get = (lambda k: pairs.get(k)) if isinstance(pairs, dict) else (lambda k: getattr(pairs, k, None))
        if get("angles") is None and get("arrays") is not None:
            arrays = get("arrays")
            get = arrays.get  # noqa: F811
        angles, windows, latent, split = get("angles"), get("windows"), get("latent"), get("split")
    angles = np.asarray(angles, dtype=np.float32)
    windows = np.asarray(windows, dtype=np.float32)
    if angles.ndim != 2 or angles.shape[1] != 12:
        raise ValueError(f"operator angles must be (N, 12) degrees, got {angles.shape}")
    if windows.shape[1:] != (2, 14) or len(windows) != len(angles):
        raise ValueError(f"robot windows must be (N, 2, 14) matching {len(angles)} angle rows, got {windows.shape}")
    return PairArrays(angles, windows, None if latent is None else np.asarray(latent, np.float32),
                      None if split is None else np.asarray(split, np.uint8))


def trained_ranges(pairs: Any, seed: int = 0) -> InputRanges:
    """The operator angle ranges of the pairs a mapper trains on (their train split): what inference clamps to."""
    p = as_pairs(pairs)
    tr, _ = _split_masks(p, seed)
    return ranges_from_angles(p.angles[tr])


def _split_masks(p: PairArrays, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) masks: the pairs' own split when present (test frames go to neither)."""
    if p.split is not None and np.any(p.split == 1):
        return p.split == 0, p.split == 1
    rng = np.random.default_rng(seed)
    val = rng.random(len(p.angles)) < 0.1
    return ~val, val


def wrapped(d: torch.Tensor) -> torch.Tensor:
    """Angle differences (rad) wrapped into (-pi, pi]: atan2 of their sine and cosine, differentiable."""
    return torch.atan2(torch.sin(d), torch.cos(d))


@torch.no_grad()
def pipeline_joint_mae_deg(vae: GRUVAE, mapper: LatentMapper, angles: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Per-joint |error| (deg) of operator angles -> mapper -> decoder step 0 against the window's step 0, (7,)."""
    mapper.eval()
    vae.eval()
    z = mapper(torch.from_numpy(human_features(angles).astype(np.float32)))
    q_hat = features_to_angles(vae.decode(z)[:, 0])
    q = features_to_angles(torch.from_numpy(np.asarray(windows[:, 0], np.float32)))
    d = wrapped(q_hat - q).abs()
    return np.rad2deg(d.double().mean(0).numpy())


@torch.no_grad()
def baseline_joint_mae_deg(baseline: DirectBaseline, angles: np.ndarray, windows: np.ndarray) -> np.ndarray:
    baseline.eval()
    y = baseline(torch.from_numpy(human_features(angles).astype(np.float32)))
    target = torch.from_numpy(np.asarray(windows[:, :1], np.float32))
    return np.rad2deg(angular_error(y[:, None], target)[:, 0].double().mean(0).numpy())


def _fit_feedforward(model: LatentMapper, x: torch.Tensor, y: torch.Tensor, val: tuple[torch.Tensor, torch.Tensor],
                     loss_target: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], *,
                     t: MapperTraining, steps: int | None, seed: int, desc: str, progress: bool,
                     report: Report | None, should_stop: ShouldStop | None, extra_eval: Callable[[], dict] | None,
                     progress_span: tuple[float, float], device: str = "cpu",
                     extra_loss: Callable[[nn.Module, torch.Tensor], torch.Tensor] | None = None,
                     weights: torch.Tensor | None = None) -> list[dict[str, float]]:
    """`extra_loss(net, batch indices)`: a further training term that needs the network itself (the spin
    prior), added to `loss_target(net(x[idx]), y[idx])`. `weights` (len(x),): batches are drawn in proportion
    to them (`_optimise`)."""
    n_steps = steps or max(1, t.epochs * math.ceil(len(x) / t.batch))
    dev = _device(device)
    if dev.type != "cpu":
        model.to(dev)
        x, y, val = x.to(dev), y.to(dev), (val[0].to(dev), val[1].to(dev))
        extra_eval = None  # its decoder runs on the CPU

    def loss_fn(net: nn.Module, idx: torch.Tensor, step: int) -> tuple[torch.Tensor, dict[str, float]]:
        value = loss_target(net(x[idx]), y[idx])
        if extra_loss is not None:
            value = value + extra_loss(net, idx)
        return value, {}

    def eval_fn() -> dict[str, float]:
        out = {}
        if len(val[0]):
            out["val_loss"] = float(loss_target(model(val[0]), val[1]))
        if extra_eval is not None:
            out.update(extra_eval())
        return out

    history = _optimise(model, n=len(x), steps=n_steps, batch=t.batch, lr=t.lr, lr_min=t.lr_min,
                        warmup=t.warmup, seed=seed, loss_fn=loss_fn, eval_fn=eval_fn, eval_every=t.eval_every,
                        desc=desc, progress=progress, report=report, should_stop=should_stop,
                        progress_span=progress_span, weights=weights)
    model.to("cpu")
    return history


def _mapper_loss(vae: GRUVAE, loss: MapperLoss, robot: str) -> tuple[
        Callable[[np.ndarray], np.ndarray], Callable[[torch.Tensor, torch.Tensor], torch.Tensor]]:
    """(targets_of(windows) -> (N, k) float32 targets, loss(predicted latent, targets)) for `loss`: the targets
    are the latent means, then (terms through the decoder only) the command step's joints, tool position and
    tool approach axis."""
    n_lat = vae.config.latent
    if not loss.through_decoder:
        def latent_only(windows: np.ndarray) -> np.ndarray:
            return encode_means(vae, windows)
        return latent_only, lambda z, y: loss.latent * F.l1_loss(z, y)

    fk = TorchToolPose(Kinematics(get_robot(robot)))
    decoder = _FrozenDecoder(vae)

    def targets_of(windows: np.ndarray) -> np.ndarray:
        q = features_to_angles(torch.from_numpy(np.asarray(windows[:, 0], np.float32)))
        with torch.no_grad():
            xyz, rot = fk(q)
        return np.concatenate([encode_means(vae, windows), q.numpy(), xyz.numpy(), rot[:, :, 2].numpy()],
                              axis=1).astype(np.float32)

    def fn(z: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        total = loss.latent * F.l1_loss(z, y[:, :n_lat]) if loss.latent else z.new_zeros(())
        q_hat = features_to_angles(decoder(z))
        q = y[:, n_lat:n_lat + 7]
        d = q_hat - q
        err = wrapped(d)
        if loss.joint:
            total = total + loss.joint * err.abs().mean()
        if loss.null_space:
            spin = err[:, 4] - err[:, 6]
            total = total + loss.null_space * wrapped(spin).abs().mean()
        if loss.tool or loss.approach:
            xyz, rot = fk(q_hat)
            if loss.tool:
                total = total + loss.tool * 10.0 * (xyz - y[:, n_lat + 7:n_lat + 10]).norm(dim=1).mean()
            if loss.approach:
                total = total + loss.approach * (rot[:, :, 2] - y[:, n_lat + 10:n_lat + 13]).norm(dim=1).mean()
        return total

    return targets_of, fn


#: The spin prior's step: each shoulder and elbow angle moves by N(0, SPIN_STEP_DEG^2) degrees.
SPIN_STEP_DEG = 5.0
#: Frames of each batch the spin prior is evaluated on (a second decoder pass over them).
SPIN_BATCH = 256
#: The operator angles the spin prior moves (`ANGLE_NAMES` indices: jRightShoulder x/y/z, jRightElbow x/y/z):
#: abduction, flexion, rotation, elbow flexion and pronation, whose sweeps must not spin the wrist.
SPIN_ANGLES = (3, 4, 5, 6, 7, 8)


def null_space_spin(d: torch.Tensor) -> torch.Tensor:
    """(B, 7) joint changes (rad) -> (B,) the part of the J5 and J7 changes that cancels in J5 + J7:
    (|d5| + |d7| - |d5 + d7|) / 2 (app.learning.sweeps' spin, per step)."""
    d5, d7 = d[:, 4], d[:, 6]
    return 0.5 * (d5.abs() + d7.abs() - (d5 + d7).abs())


def _spin_prior(vae: GRUVAE, weight: float, angles_deg: np.ndarray, seed: int
                ) -> Callable[[nn.Module, torch.Tensor], torch.Tensor]:
    """The `MapperLoss.spin` term: `weight` * mean null-space spin of the decoded command between each frame
    and the frame with its shoulder and elbow angles moved by a random step (see `MapperLoss`)."""
    decoder = _FrozenDecoder(vae)
    angles = torch.from_numpy(np.deg2rad(np.asarray(angles_deg, np.float32)))
    cols = torch.tensor(SPIN_ANGLES)
    gen = torch.Generator().manual_seed(seed * 7919 + 17)

    def features(a: torch.Tensor) -> torch.Tensor:
        return torch.cat([torch.cos(a), torch.sin(a)], dim=1)

    def term(net: nn.Module, idx: torch.Tensor) -> torch.Tensor:
        a = angles[idx[:SPIN_BATCH]]
        step = torch.zeros_like(a)
        step[:, cols] = torch.randn(len(a), len(cols), generator=gen) * math.radians(SPIN_STEP_DEG)
        dev = next(net.parameters()).device
        q = features_to_angles(decoder(net(features(torch.cat([a, a + step])).to(dev))))
        d = q[len(a):] - q[:len(a)]
        return weight * null_space_spin(wrapped(d)).mean()

    return term


class _FrozenDecoder:
    """The VAE's decoded command step (B, latent) -> (B, 14), with its weights out of the optimiser's reach
    (no gradient is kept for them; the mapper's flows through)."""

    def __init__(self, vae: GRUVAE) -> None:
        self.vae = copy.deepcopy(vae).eval()
        for prm in self.vae.parameters():
            prm.requires_grad_(False)

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        """Step 0 alone: the decoder is causal from h0 = 0, so one GRU step gives exactly `decode(z)[:, 0]`."""
        vae = self.vae
        if vae.feature_mean.device != z.device:
            vae.to(z.device)
        out, _ = vae.decoder(z.unsqueeze(1))  # (B, 1, hidden)
        return vae.to_features(out[:, 0]) * vae.feature_std + vae.feature_mean


def train_mapper(pairs: Any, vae: GRUVAE, config: MapperConfig | None = None, *, seed: int = 0,
                 steps: int | None = None, training: MapperTraining | None = None, init: LatentMapper | None = None,
                 progress: bool = True, report: Report | None = None, should_stop: ShouldStop | None = None,
                 progress_span: tuple[float, float] = (0.0, 1.0), loss: MapperLoss = PAPER_LOSS,
                 robot: str = "gen3", device: str = "cpu") -> tuple[LatentMapper, dict[str, Any]]:
    """Operator features -> latent means, Adam 1e-3; `loss` says what is minimised (default: the paper's latent
    MAE). Targets are always recomputed with `vae`'s encoder so the mapper matches the decoder it will drive.
    Batches are drawn in proportion to the pairs' `weight` when they have one (`PairArrays.weight`)."""
    torch.manual_seed(seed)
    p = as_pairs(pairs)
    t = training or MapperTraining()
    targets_of, loss_fn = _mapper_loss(vae, loss, robot)
    target = targets_of(p.windows)
    n_lat = vae.config.latent
    feats = human_features(p.angles).astype(np.float32)
    tr, va = _split_masks(p, seed)
    x, y = torch.from_numpy(feats[tr]), torch.from_numpy(target[tr])
    vx, vy = torch.from_numpy(feats[va]), torch.from_numpy(target[va])
    mapper = init if init is not None else LatentMapper(
        config or MapperConfig(outputs=vae.config.latent, dropout=MAPPER_DROPOUT))
    if init is None:
        mapper.set_stats(x, y[:, :n_lat])
    start = time.perf_counter()
    spin = _spin_prior(vae, loss.spin, p.angles[tr], seed) if loss.spin else None
    weights = None if p.weight is None else torch.from_numpy(np.asarray(p.weight, np.float64)[tr])
    history = _fit_feedforward(
        mapper, x, y, (vx, vy), loss_fn, t=t, steps=steps, seed=seed, desc="mapper", progress=progress,
        report=report, should_stop=should_stop, progress_span=progress_span, device=device, extra_loss=spin,
        weights=weights,
        extra_eval=lambda: {"val_mae_deg": float(pipeline_joint_mae_deg(vae, mapper, p.angles[va],
                                                                        p.windows[va]).mean())} if va.any() else {})
    info = {"seconds": time.perf_counter() - start, "history": history, "schedule": asdict(t), "seed": seed,
            "loss": asdict(loss), "train_pairs": int(tr.sum()), "val_pairs": int(va.sum())}
    if va.any():
        with torch.no_grad():
            info["val_latent_mae"] = float(F.l1_loss(mapper(vx), vy[:, :n_lat]))
        info["val_joint_mae_deg"] = [round(float(v), 4) for v in pipeline_joint_mae_deg(vae, mapper, p.angles[va],
                                                                                        p.windows[va])]
    return mapper, info


def train_baseline(pairs: Any, config: MapperConfig | None = None, *, seed: int = 0, steps: int | None = None,
                   training: MapperTraining | None = None, progress: bool = True, report: Report | None = None,
                   should_stop: ShouldStop | None = None, progress_span: tuple[float, float] = (0.0, 1.0),
                   device: str = "cpu") -> tuple[DirectBaseline, dict[str, Any]]:
    """The paper's comparison: operator features -> the 14 robot values of the command step, MAE, Adam 1e-3."""
    torch.manual_seed(seed)
    p = as_pairs(pairs)
    t = training or MapperTraining()
    feats = human_features(p.angles).astype(np.float32)
    target = p.windows[:, 0].astype(np.float32)  # (N, 14): the command step
    tr, va = _split_masks(p, seed)
    x, y = torch.from_numpy(feats[tr]), torch.from_numpy(target[tr])
    vx, vy = torch.from_numpy(feats[va]), torch.from_numpy(target[va])
    base = DirectBaseline(config or replace(baseline_config(), dropout=MAPPER_DROPOUT))
    base.set_stats(x, y)
    start = time.perf_counter()
    history = _fit_feedforward(base, x, y, (vx, vy), F.l1_loss, t=t, steps=steps, seed=seed, desc="baseline",
                               progress=progress, report=report, should_stop=should_stop, extra_eval=None,
                               progress_span=progress_span, device=device)
    info = {"seconds": time.perf_counter() - start, "history": history, "schedule": asdict(t), "seed": seed}
    if va.any():
        info["val_joint_mae_deg"] = [round(float(v), 4) for v in baseline_joint_mae_deg(base, p.angles[va],
                                                                                        p.windows[va])]
    return base, info


# ----------------------------------------------------------------------------------------------- CLI

def _threads(args: argparse.Namespace) -> None:
    n = getattr(args, "threads", 0) or os.cpu_count() or 1
    torch.set_num_threads(max(1, n // max(1, int(os.environ.get("WORLD_SIZE", "1")))))


def _robot_dataset(path: str | None) -> Any:
    """The robot dataset at `path` (default file), generated and saved first when the default is missing."""
    if path is None and not default_path().exists():
        print(f"{default_path()} is missing: generating it (embody dataset robot)")
        arrays, meta = generate_robot_dataset(progress=True)
        save_robot_dataset(arrays, meta)
    return load_robot_dataset(path)


def _vae_schedule(args: argparse.Namespace, n_windows: int) -> VAETraining:
    t = VAETraining.paper(n_windows) if args.paper_schedule else VAETraining()
    if args.no_anneal:
        t = replace(t, anneal=False)
    if args.steps:
        t = replace(t, steps=args.steps)
    if args.batch_size:
        t = replace(t, batch=args.batch_size)
    return t


def _method(args: argparse.Namespace) -> MapperMethod:
    return METHODS["paper" if getattr(args, "paper", False) else "default"]


def _mapper_schedule(args: argparse.Namespace) -> MapperTraining:
    t = MapperTraining.paper() if args.paper_schedule else _method(args).training
    return replace(t, batch=args.batch_size) if args.batch_size else t


def _operator_pairs(path: str | None, vae: GRUVAE, seed: int, *, rebuild: bool = False,
                    save: bool = True, actions: str = "extended") -> tuple[Any, str]:
    """(pairs, content hash): the given operator pairs file, else the profile-1 pairs of the demonstration set
    `actions` (data/operator_profile1.safetensors for the default set, ..._<set>.safetensors otherwise); built
    and saved there when missing or when `rebuild` (the default chain: its latents must come from the VAE just
    trained). Trainers recompute latents with their own VAE either way."""
    default = od.default_path(1)
    file = Path(path) if path else (default if actions == DEFAULT_ACTION_SET
                                    else default.with_name(f"{default.stem}_{actions}{default.suffix}"))
    if file.exists() and not rebuild:
        ds = od.load_operator_dataset(file)
    else:
        if path and not file.exists():
            raise FileNotFoundError(f"{file}: no such operator pairs file")
        print(f"building the profile-1 operator pairs of the {actions!r} demonstrations")
        ds = od.build_operator_dataset(profile=1, vae=vae, seed=seed, actions=ACTION_SETS[actions])
        if save:
            od.save_operator_dataset(ds, file)
            print(f"wrote {file}")
    return ds, str(getattr(ds, "content_hash", ""))


def _pair_metrics(vae: GRUVAE, mapper: LatentMapper | None, baseline: DirectBaseline | None,
                  pairs: PairArrays) -> dict[str, Any]:
    """Joint MAE (deg) of the pipeline and the baseline on the pairs' test split (val when there is none)."""
    code = 2 if pairs.split is not None and np.any(pairs.split == 2) else 1
    if pairs.split is None or not np.any(pairs.split == code):
        return {}
    m = pairs.split == code
    out: dict[str, Any] = {"split": "test" if code == 2 else "val", "pairs": int(m.sum())}
    if mapper is not None:
        j = pipeline_joint_mae_deg(vae, mapper, pairs.angles[m], pairs.windows[m])
        z = encode_means(vae, pairs.windows[m])
        with torch.no_grad():
            z_hat = mapper(torch.from_numpy(human_features(pairs.angles[m]).astype(np.float32))).numpy()
        out.update(mapper_latent_mae=float(np.abs(z_hat - z).mean()), pipeline_joint_mae_deg=float(j.mean()),
                   pipeline_joint_mae_deg_per_joint=[round(float(v), 4) for v in j])
    if baseline is not None:
        b = baseline_joint_mae_deg(baseline, pairs.angles[m], pairs.windows[m])
        out.update(baseline_joint_mae_deg=float(b.mean()),
                   baseline_joint_mae_deg_per_joint=[round(float(v), 4) for v in b])
    return out


def brief(info: dict[str, Any]) -> dict[str, Any]:
    """Training info without the full history (kept small in the bundle's metadata)."""
    out = {k: v for k, v in info.items() if k != "history"}
    out["final"] = info["history"][-1] if info.get("history") else {}
    return out


def _vae_metrics(info: dict[str, Any]) -> dict[str, Any]:
    keys = ("test_joint_mae_deg", "test_mae_deg", "test_worst_deg", "test_step0_joint_mae_deg", "seconds")
    return {f"vae_{k}": info[k] for k in keys if k in info}


def _save(bundle: Any, out: Path, d: Dist) -> None:
    if d.main:
        save_bundle(bundle, out, overwrite=True)
        print(f"wrote {out} (bundle {bundle.id})")


def _print_vae(info: dict[str, Any]) -> None:
    if "test_joint_mae_deg" in info:
        joints = ", ".join(f"J{i + 1} {v:.2f}" for i, v in enumerate(info["test_joint_mae_deg"]))
        print(f"VAE test reconstruction MAE (deg): {joints}; mean {info['test_mae_deg']:.3f}, "
              f"worst {info['test_worst_deg']:.3f}; trained in {info['seconds']:.0f} s")


def _mapper_config(vae: GRUVAE, method: MapperMethod) -> MapperConfig:
    return MapperConfig(outputs=vae.config.latent, dropout=method.dropout)


def _baseline_config(method: MapperMethod) -> MapperConfig:
    return replace(baseline_config(), dropout=method.dropout)


def _given_vae(path: str, robot_ds: Any) -> tuple[GRUVAE, dict[str, Any]]:
    """The VAE of a bundle written by `embody train vae` (its training record as the info), refused when it was
    trained on another robot dataset than the current one."""
    b = load_bundle(path)
    trained_on = str((b.metadata.get("dataset_hashes") or {}).get("robot"))
    recorded = (b.metadata.get("dataset_fingerprints") or {}).get("robot")
    if not same_dataset(robot_ds.arrays(), trained_on, recorded):
        raise ValueError(f"--vae {path}: trained on robot dataset {trained_on}, the current one is "
                         f"{robot_ds.content_hash}")
    info = dict((b.metadata.get("training") or {}).get("vae") or {})
    info.update((k[len("vae_"):], v) for k, v in (b.metadata.get("metrics") or {}).items() if k.startswith("vae_"))
    info.setdefault("seconds", 0.0)
    info["history"] = [info["final"]] if info.get("final") else []
    info["from"] = f"{path} (bundle {b.id})"
    return b.vae, info


def cli_main(args: argparse.Namespace) -> int:
    """`embody train vae|mapper|baseline|default` (arguments in app.learning.commands)."""
    _threads(args)
    d = distributed()
    cmd = args.train_command
    method = _method(args)
    if cmd in ("vae", "default"):
        robot_ds = _robot_dataset(args.dataset if cmd == "vae" else None)
        if cmd == "default" and getattr(args, "vae", None):
            vae, vinfo = _given_vae(args.vae, robot_ds)
        else:
            t = _vae_schedule(args, int((robot_ds.split == 0).sum()))
            vae, vinfo = train_vae(robot_ds, seed=args.seed, training=t, device=args.device)
        if d.main:
            _print_vae(vinfo)
        hashes = {"robot": robot_ds.content_hash}
        if cmd == "vae":
            bundle = new_bundle(vae, dataset_hashes=hashes, training={"vae": brief(vinfo)},
                                metrics=_vae_metrics(vinfo),
                                dataset_fingerprints={"robot": fingerprint(robot_ds.arrays())})
            _save(bundle, Path(args.out) if args.out else data_dir() / "vae.safetensors", d)
            return 0
        ds, digest = _operator_pairs(None, vae, args.seed, rebuild=True, save=d.main, actions=method.actions)
        pairs = as_pairs(ds)
        mt = _mapper_schedule(args)
        mapper, minfo = train_mapper(pairs, vae, _mapper_config(vae, method), seed=args.seed, steps=args.steps,
                                     training=mt, loss=method.loss, device=args.device)
        baseline, binfo = train_baseline(pairs, _baseline_config(method), seed=args.seed, steps=args.steps,
                                         training=mt, device=args.device)
        metrics = {**_vae_metrics(vinfo), **_pair_metrics(vae, mapper, baseline, pairs)}
        command = "embody train default" + (" --paper" if method.name == "paper" else "")
        fingerprints = {"robot": fingerprint(robot_ds.arrays()), "operator_profile1": fingerprint(ds.arrays())}
        bundle = new_bundle(vae, mapper, baseline, dataset_hashes={**hashes, "operator_profile1": digest},
                            dataset_fingerprints=fingerprints,
                            training={"vae": brief(vinfo), "mapper": brief(minfo), "baseline": brief(binfo),
                                      "method": asdict(method), "command": command, "seed": args.seed},
                            metrics=metrics, input_ranges=trained_ranges(pairs, args.seed))
        if d.main:
            print("pairs:", {k: v for k, v in metrics.items() if not k.startswith("vae_")})
        _save(bundle, Path(args.out) if args.out else models_dir() / "default.safetensors", d)
        return 0
    base_path = Path(args.bundle) if args.bundle else models_dir() / "default.safetensors"
    base = load_bundle(base_path)
    ds, digest = _operator_pairs(args.dataset, base.vae, args.seed, actions=method.actions)
    pairs = as_pairs(ds)
    mt = _mapper_schedule(args)
    mapper, baseline = base.mapper, base.baseline
    if cmd == "mapper":
        mapper, info = train_mapper(pairs, base.vae, _mapper_config(base.vae, method), seed=args.seed,
                                    steps=args.steps, training=mt, loss=method.loss, device=args.device)
    elif cmd == "baseline":
        baseline, info = train_baseline(pairs, _baseline_config(method), seed=args.seed, steps=args.steps,
                                        training=mt, device=args.device)
    else:
        raise SystemExit(f"unknown model {cmd!r}; models: vae, mapper, baseline, default")
    if d.main:
        print(f"{cmd}: trained in {info['seconds']:.1f} s; held-out joint MAE (deg): {info.get('val_joint_mae_deg')}")
    metrics = {**(base.metadata.get("metrics") or {}), **_pair_metrics(base.vae, mapper, baseline, pairs)}
    training = {**(base.metadata.get("training") or {}), cmd: brief(info)}
    hashes = {**(base.metadata.get("dataset_hashes") or {}), "operator_pairs": digest}
    ranges = trained_ranges(pairs, args.seed) if cmd == "mapper" else (
        ranges_of_metadata(base.metadata) if base.metadata.get("input_ranges") else None)
    bundle = new_bundle(base.vae, mapper, baseline, robot=base.robot, dataset_hashes=hashes, training=training,
                        metrics=metrics, parent=base.id, input_ranges=ranges)
    _save(bundle, Path(args.out) if args.out else models_dir() / f"{bundle.id}.safetensors", d)
    return 0
