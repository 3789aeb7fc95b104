"""Background retraining jobs (`POST /api/training`): fine-tune a bundle's mapper, or retrain everything.

`run_training_job` runs in a separate process (the service starts it with multiprocessing spawn), reports
progress through `report`, polls `should_stop` and returns the path of the new bundle. Importing this module
does nothing but define functions, so a spawned child starts quickly and without side effects: the modules
that load torch are imported inside the functions that use them (tests/learning/test_train.py checks this).

A job is a `TrainingSpec` (its kinds, `TRAINING_KINDS`, checked there and nowhere else).

Both kinds keep the base bundle's mapper method (`app.learning.training.mapper.method_of` its metadata: the loss with its
terms through the decoder, the dropout, the schedule) and record it in the new bundle, so a retrain or a
calibration fine-tune optimises what the shipped mapper was trained for and a child's child still knows it.
"mapper": the base VAE is kept; the base mapper is fine-tuned (Adam 3e-4) on the pairs with the method's loss,
latents recomputed with the base encoder. "full": the VAE is retrained on the robot dataset, then a new mapper
and baseline are trained with the method (the old mapper would drive a latent space that no longer exists). Either way the new bundle is validated on
held-out pairs (before/after latent MAE and joint MAE in its metrics), written atomically as
`<id>.safetensors` in out_dir (never overwriting), with `parent` = the base bundle's id. It is not activated.
"""

from __future__ import annotations

import copy
import hashlib
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Final, Literal, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from app.learning.input_ranges import of_metadata as ranges_of_metadata

Report = Callable[[dict[str, Any]], None]
TrainingKind = Literal["mapper", "full"]
TRAINING_KINDS: Final[tuple[str, ...]] = get_args(TrainingKind)
HOLDOUT_FRACTION = 0.15
FINE_TUNE_LR = 3e-4
DEFAULT_FINE_TUNE_STEPS = 3000


class TrainingSpec(BaseModel):
    """One retraining job: what it starts from, what it learns from, how long, where the new bundle goes."""

    model_config = ConfigDict(extra="forbid")

    kind: TrainingKind = Field("mapper", description="mapper: fine-tune the base mapper; full: VAE + mapper + "
                               "baseline retrained")
    base_bundle: Path = Field(description="the bundle to start from (its VAE encodes the recordings' windows)")
    recordings: list[Path] = Field(default_factory=list, description="MCAP demonstrations (app.learning.pairs)")
    include_base_pairs: bool = Field(True, description="add data/operator_profile1.safetensors (built if missing)")
    seed: int = 0
    steps: int | None = Field(None, ge=1, description="mapper steps (default: the fast schedule)")
    vae_steps: int | None = Field(None, ge=1, description='VAE steps ("full" only)')
    out_dir: Path = Field(Path("."), description="where the new bundle is written")
    lr: float | None = Field(None, gt=0.0, description=f'"mapper" only: the fine-tune\'s Adam learning rate '
                             f"(default {FINE_TUNE_LR:g}, decaying to a tenth of it)")
    recording_fraction: float | None = Field(
        None, ge=0.0, le=1.0, description='"mapper" only: the share of each fine-tune batch drawn from the '
        "recordings' pairs, the rest from the base pairs (default: in proportion to their numbers)")

    @field_validator("kind", mode="before")
    @classmethod
    def _known_kind(cls, value: Any) -> Any:
        if value not in TRAINING_KINDS:
            raise ValueError(f"unknown training kind {value!r}; kinds: {', '.join(TRAINING_KINDS)}")
        return value

    @model_validator(mode="after")
    def _fraction_for_a_fine_tune(self) -> TrainingSpec:
        if self.recording_fraction is not None and self.kind != "mapper":
            raise ValueError("recording_fraction weighs a mapper fine-tune's batches; kind 'full' takes none")
        if self.lr is not None and self.kind != "mapper":
            raise ValueError("lr is a mapper fine-tune's; kind 'full' keeps the method's schedule")
        return self


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_operator_pairs(path: Path) -> Any:
    """Operator pairs file -> PairArrays (angles, windows, split), via the operator dataset's own loader."""
    from app.learning.operator_dataset import load_operator_dataset
    from app.learning.training.mapper import as_pairs

    ds = load_operator_dataset(path)
    p = as_pairs(ds)
    p.hashes = [str(getattr(ds, "content_hash", ""))]
    return p


def _holdout(n: int, seed: int) -> np.ndarray:
    """Held-out mask in contiguous blocks of 40 frames (one second at 40 Hz), so neighbours of a validation
    frame are not in training."""
    rng = np.random.default_rng(seed)
    blocks = np.arange(n) // 40
    chosen = rng.random(blocks.max() + 1 if n else 0) < HOLDOUT_FRACTION
    mask = chosen[blocks] if n else np.zeros(0, bool)
    if n >= 2 and not mask.any():
        mask[-max(1, n // 10):] = True
    return mask


def _gather_pairs(spec: TrainingSpec) -> tuple[Any, dict[str, Any]]:
    """All training pairs with a split (0 train, 1 held out) and the hashes of where they came from."""
    from app.core.paths import data_dir
    from app.learning.pairs import load_pairs_from_recordings
    from app.learning.training.mapper import PairArrays

    seed = spec.seed
    angles, windows, split, hashes = [], [], [], {}
    recordings = spec.recordings
    if recordings:
        a, w = load_pairs_from_recordings(recordings)
        angles.append(a)
        windows.append(w)
        split.append(np.where(_holdout(len(a), seed), 1, 0).astype(np.uint8))
        hashes["recordings"] = {p.name: _file_hash(p)[:16] for p in recordings}
    base_path = data_dir() / "operator_profile1.safetensors"
    if spec.include_base_pairs and not base_path.exists():
        # A fresh install has no generated data: build the base pairs (about 10 s; only the robot windows are
        # used here, the latents are recomputed with the base encoder).
        from app.learning.operator_dataset import build_operator_dataset, save_operator_dataset

        save_operator_dataset(build_operator_dataset(profile=1, vae=None, seed=0, progress=False), base_path)
    if spec.include_base_pairs and base_path.exists():
        base = load_operator_pairs(base_path)
        s = base.split if base.split is not None else np.where(_holdout(len(base.angles), seed), 1, 0)
        angles.append(base.angles)
        windows.append(base.windows)
        split.append(np.where(s == 0, 0, np.where(s == 1, 1, 2)).astype(np.uint8))
        hashes["operator_profile1"] = base.hashes[0] if base.hashes else _file_hash(base_path)
    if not angles:
        raise ValueError("no training pairs: give recordings with demonstration pairs, or generate "
                         "data/operator_profile1.safetensors (`embody dataset operator`)")
    pairs = PairArrays(np.concatenate(angles), np.concatenate(windows), None, np.concatenate(split))
    if not np.any(pairs.split == 1):
        raise ValueError(f"only {len(pairs.angles)} pairs: too few to hold any out for validation")
    if spec.recording_fraction is not None and recordings and len(angles) == 2:
        pairs.weight = _batch_weights(len(angles[0]), pairs.split, spec.recording_fraction)
    return pairs, hashes


def _batch_weights(n_recorded: int, split: np.ndarray, fraction: float) -> np.ndarray | None:
    """Per-pair draw weights with which `fraction` of a batch's expected pairs are the first `n_recorded` (the
    recordings'), the rest the base pairs, each group's training pairs alike; None when a group has none."""
    recorded = np.arange(len(split)) < n_recorded
    train = split == 0
    n_rec, n_base = int(np.sum(train & recorded)), int(np.sum(train & ~recorded))
    if not n_rec or not n_base:
        return None
    return np.where(recorded, fraction / n_rec, (1.0 - fraction) / n_base)


def _evaluate(vae: Any, mapper: Any, pairs: Any) -> dict[str, float]:
    import torch

    from app.learning.features import human_features
    from app.learning.training.mapper import pipeline_joint_mae_deg
    from app.learning.vae import encode_means

    held = pairs.split == 1
    a, w = pairs.angles[held], pairs.windows[held]
    with torch.no_grad():
        z_hat = mapper(torch.from_numpy(human_features(a).astype(np.float32))).numpy()
    latent_mae = float(np.abs(z_hat - encode_means(vae, w)).mean())
    joint = pipeline_joint_mae_deg(vae, mapper, a, w)
    return {"latent_mae": latent_mae, "joint_mae_deg": float(joint.mean()),
            "joint_mae_deg_per_joint": [round(float(v), 4) for v in joint], "pairs": int(held.sum())}


def run_training_job(spec: TrainingSpec | dict[str, Any], report: Report, should_stop: Callable[[], bool]) -> str:
    """Run one job (see the module docstring); returns the new bundle's path. Raises `Cancelled` when stopped,
    a `ValueError` (pydantic's ValidationError) for a spec that is not a `TrainingSpec`."""
    import torch

    from app.learning.bundle import load_bundle, new_bundle, save_bundle
    from app.learning.mapper import MapperConfig, baseline_config
    from app.learning.training.loop import Cancelled, brief
    from app.learning.training.mapper import (
        MapperTraining,
        method_of,
        train_baseline,
        train_mapper,
        trained_ranges,
    )
    from app.learning.training.vae import train_vae

    spec = TrainingSpec.model_validate(spec)
    started_wall, started_cpu = time.perf_counter(), time.process_time()
    kind, out_dir, seed, steps = spec.kind, spec.out_dir, spec.seed, spec.steps
    torch.manual_seed(seed)
    report({"progress": 0.0, "step": 0, "loss": None, "val_loss": None, "phase": "loading"})
    base = load_bundle(spec.base_bundle)
    if base.mapper is None and kind == "mapper":
        raise ValueError(f"base bundle {base.id} has no mapper to fine-tune; use kind 'full'")
    pairs, hashes = _gather_pairs(spec)
    if should_stop():
        raise Cancelled("stopped before training")
    before = _evaluate(base.vae, base.mapper, pairs) if base.mapper is not None else None
    method = method_of(base.metadata)
    training: dict[str, Any] = {"job": spec.model_dump(mode="json", exclude={"out_dir"}), "kind": kind,
                                "method": asdict(method)}
    dataset_hashes = dict(base.metadata.get("dataset_hashes") or {})
    dataset_hashes.update(hashes)

    if kind == "mapper":
        vae, baseline = base.vae, base.baseline
        lr = spec.lr or FINE_TUNE_LR
        t = MapperTraining(lr=lr, lr_min=lr / 10, eval_every=100)
        mapper, info = train_mapper(pairs, vae, seed=seed, steps=int(steps or DEFAULT_FINE_TUNE_STEPS),
                                    training=t, init=copy.deepcopy(base.mapper), progress=False, report=report,
                                    should_stop=should_stop, progress_span=(0.0, 0.95), loss=method.loss,
                                    robot=base.robot)
        training["mapper"] = brief(info)
    else:
        from app.learning.robot_dataset import load_robot_dataset

        robot_ds = load_robot_dataset()
        vae_steps = spec.vae_steps
        vae, vinfo = train_vae(robot_ds, base.vae.config, steps=int(vae_steps) if vae_steps else None, seed=seed,
                               progress=False, report=report, should_stop=should_stop, progress_span=(0.0, 0.7))
        dataset_hashes["robot"] = robot_ds.content_hash
        schedule = replace(method.training, eval_every=200)
        mapper, info = train_mapper(pairs, vae, MapperConfig(outputs=vae.config.latent, dropout=method.dropout),
                                    seed=seed, steps=int(steps) if steps else None, progress=False, report=report,
                                    should_stop=should_stop, progress_span=(0.7, 0.9), training=schedule,
                                    loss=method.loss, robot=base.robot)
        baseline, binfo = train_baseline(pairs, replace(baseline_config(), dropout=method.dropout), seed=seed,
                                         steps=int(steps) if steps else None, progress=False, report=report,
                                         should_stop=should_stop, progress_span=(0.9, 0.97), training=schedule)
        training.update(vae=brief(vinfo), mapper=brief(info), baseline=brief(binfo))
    if should_stop():
        raise Cancelled("stopped after training; nothing written")
    after = _evaluate(vae, mapper, pairs)
    # the job's own time, loading and validation included (CPU: this process's, all its threads)
    training["wall_s"] = round(time.perf_counter() - started_wall, 2)
    training["cpu_s"] = round(time.process_time() - started_cpu, 2)
    metrics = dict(base.metadata.get("metrics") or {})
    metrics["retrain"] = {"before": before, "after": after}
    if kind == "full" and "test_joint_mae_deg" in training["vae"]:
        metrics["vae_test_joint_mae_deg"] = training["vae"]["test_joint_mae_deg"]
    # The mapper now knows the base's range (fine-tuned) or the base pairs' (retrained) and the recordings'.
    ranges = ranges_of_metadata(base.metadata).union(trained_ranges(pairs, seed), "base + recordings")
    bundle = new_bundle(vae, mapper, baseline, robot=base.robot, dataset_hashes=dataset_hashes,
                        training=training, metrics=metrics, parent=base.id, input_ranges=ranges)
    path = out_dir / f"{bundle.id}.safetensors"
    if not path.exists():
        save_bundle(bundle, path)
    report({"progress": 1.0, "step": info["history"][-1]["step"] if info["history"] else 0,
            "loss": info["history"][-1]["loss"] if info["history"] else None,
            "val_loss": after["latent_mae"], "bundle": str(path)})
    return str(path)


