"""Training the latent mapper and the direct baseline on operator pairs, and the named methods they follow.

`METHODS` holds the paper's configuration and the shipped default (dropout, loss, demonstrations, schedule;
docs/learning.md says why each part); `method_of` reads the one a bundle was trained with. `train_mapper` fits
operator features -> latent means through `app.learning.training.losses`; `train_baseline` fits the paper's
comparison, operator features -> the 14 robot values of the command step. Mapper schedule: the paper's 500
epochs at batch 256, Adam 1e-3 (`MapperTraining.paper`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from app.learning.features import human_features
from app.learning.input_ranges import InputRanges
from app.learning.input_ranges import from_angles as ranges_from_angles
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig, baseline_config
from app.learning.training.loop import Report, ShouldStop, optimise, torch_device
from app.learning.training.losses import PAPER_LOSS, MapperLoss, mapper_loss, spin_prior, wrapped, wrist_prior
from app.learning.vae import GRUVAE, angular_error, features_to_angles
from app.operator.actions import DEFAULT_ACTION_SET

#: Dropout of the trained mapper and baseline. The paper's 0.5 (the MapperConfig default) measured worse on the
#: profile-1 validation split: joint MAE through the decoder 5.39 deg at 0.5, 3.79 at 0.1, 3.85 at 0.0.
MAPPER_DROPOUT = 0.1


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
    to them (`loop.optimise`)."""
    n_steps = steps or max(1, t.epochs * math.ceil(len(x) / t.batch))
    dev = torch_device(device)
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

    history = optimise(model, n=len(x), steps=n_steps, batch=t.batch, lr=t.lr, lr_min=t.lr_min,
                       warmup=t.warmup, seed=seed, loss_fn=loss_fn, eval_fn=eval_fn, eval_every=t.eval_every,
                       desc=desc, progress=progress, report=report, should_stop=should_stop,
                       progress_span=progress_span, weights=weights)
    model.to("cpu")
    return history


def _priors(vae: GRUVAE, loss: MapperLoss, angles_deg: np.ndarray, seed: int
            ) -> Callable[[nn.Module, torch.Tensor], torch.Tensor] | None:
    """The loss's terms that need the network itself (the spin and the wrist priors), summed; None without."""
    terms = ([spin_prior(vae, loss.spin, angles_deg, seed)] if loss.spin else []) + (
        [wrist_prior(vae, loss.wrist, angles_deg, seed)] if loss.wrist else [])
    if not terms:
        return None
    if len(terms) == 1:
        return terms[0]
    return lambda net, idx: sum(term(net, idx) for term in terms)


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
    targets_of, loss_fn = mapper_loss(vae, loss, robot)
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
    spin = _priors(vae, loss, p.angles[tr], seed)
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
