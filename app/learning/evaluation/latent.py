"""Sections 1-3 of the evaluation: the VAE's reconstruction, its decoded latent interpolations and the
latent-feature / joint correlations, for the bundle's VAE and two comparison VAEs (with and without the
annealing) trained here on a short schedule and cached under data/."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from typing import Any

import numpy as np
import torch

from app.core.paths import data_dir
from app.learning.bundle import load_bundle, new_bundle, save_bundle
from app.learning.measures import wrapped_deg
from app.learning.training.vae import VAETraining, train_vae, vae_joint_mae_deg
from app.learning.vae import features_to_angles
from app.operator.model import wrap_robot_deg

INTERPOLATION_STEPS = 100  # the paper's
COMPARE_STEPS = 2000  # optimiser steps of each comparison VAE
DECODE_BATCH = 100_000


@torch.no_grad()
def decode_joints(vae: Any, z: np.ndarray, step: int = 0) -> np.ndarray:
    """(M, latent) -> (M, 7) radians of decoded time step `step`, batched."""
    vae.eval()
    zt = torch.from_numpy(np.asarray(z, dtype=np.float32))
    out = [features_to_angles(vae.decode(zt[i:i + DECODE_BATCH])[:, step]) for i in range(0, len(zt), DECODE_BATCH)]
    return torch.cat(out).numpy().astype(np.float64)


def interpolation_study(vae: Any, trials: int, seed: int, steps: int = INTERPOLATION_STEPS) -> dict[str, Any]:
    """Latent interpolations from one fixed prior sample to `trials` others: smoothness and correlations."""
    latent = vae.config.latent
    rng = np.random.default_rng(seed)
    z0 = rng.standard_normal(latent)
    z1 = rng.standard_normal((trials, latent))
    s = np.linspace(0.0, 1.0, steps)
    z = z0 + s[None, :, None] * (z1 - z0)[:, None, :]  # (trials, steps, latent)
    q = decode_joints(vae, z.reshape(-1, latent)).reshape(trials, steps, 7)
    q_deg = wrap_robot_deg(np.rad2deg(q))  # continuous joints about their training-range middle

    step_sizes = wrapped_deg(q[:, 1:], q[:, :-1])  # (trials, steps-1, 7)
    max_step = step_sizes.max(axis=(1, 2))
    straight = wrapped_deg(q[:, -1], q[:, 0]).max(axis=1) / (steps - 1)  # the straight line's largest step
    ok = straight > 0.05
    ratio = max_step[ok] / straight[ok]

    zc = z.reshape(-1, latent) - z.reshape(-1, latent).mean(0)
    qc = q_deg.reshape(-1, 7) - q_deg.reshape(-1, 7).mean(0)
    denom = np.outer(np.linalg.norm(zc, axis=0), np.linalg.norm(qc, axis=0))
    corr = (zc.T @ qc) / np.where(denom > 0, denom, np.inf)  # (latent, 7)
    return {
        "trials": trials, "steps": steps,
        "max_step_deg": {"median": float(np.median(max_step)), "p95": float(np.percentile(max_step, 95)),
                         "max": float(max_step.max())},
        "straight_step_deg_median": float(np.median(straight)),
        "ratio": {"median": float(np.median(ratio)) if len(ratio) else float("nan"),
                  "p95": float(np.percentile(ratio, 95)) if len(ratio) else float("nan")},
        "jumps_over_10deg": float(np.mean(max_step > 10.0)),
        "correlation": corr,
        "selectivity": float(np.mean(np.abs(corr).max(axis=0))),  # per joint, its strongest latent, averaged
        "spread": float(np.mean(np.abs(corr))),
        "example": (q_deg[0], q_deg[0, 0] + s[:, None] * ((q_deg[0, -1] - q_deg[0, 0] + 180.0) % 360.0 - 180.0)),
    }



def vae_annealed(bundle: Any) -> bool:
    schedule = ((bundle.metadata.get("training") or {}).get("vae") or {}).get("schedule") or {}
    return bool(schedule.get("anneal", True))


def comparison_vae(robot_ds: Any, anneal: bool, steps: int, seed: int, progress: bool) -> tuple[Any, dict, str]:
    """A VAE trained with or without the beta annealing on a short schedule: (vae, settings, where from).

    Cached under data/, keyed by the robot dataset, the settings and the seed, so only the first run trains.
    """
    import hashlib

    training = replace(VAETraining(), anneal=anneal, steps=steps)
    settings = {**asdict(training), "seed": seed}
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]
    cache = data_dir() / (f"vae_{'anneal' if anneal else 'no_anneal'}_{robot_ds.content_hash[:12]}_{steps}_{key}"
                          ".safetensors")
    if cache.is_file():
        return load_bundle(cache).vae, settings, f"cached {cache}"
    vae, info = train_vae(robot_ds, seed=seed, training=training, progress=progress)
    bundle = new_bundle(vae, dataset_hashes={"robot": robot_ds.content_hash},
                        training={"vae": {k: v for k, v in info.items() if k != "history"}})
    try:
        save_bundle(bundle, cache, overwrite=True)
        where = f"trained now in {info['seconds']:.0f} s, cached at {cache}"
    except OSError as exc:
        where = f"trained now in {info['seconds']:.0f} s (not cached: {exc})"
    return vae, settings, where



def reconstruction(bundle: Any, robot_dataset: Any) -> dict[str, Any]:
    """Section 1: per-joint reconstruction MAE (deg) of the robot dataset's test windows, both steps and step 0."""
    test = test_windows(robot_dataset)
    return {"windows": int(len(test)), "trajectories": int(np.sum(robot_dataset.trajectory_split() == 2)),
            "joint_mae_deg": vae_joint_mae_deg(bundle.vae, test).tolist(),
            "step0_mae_deg": vae_joint_mae_deg(bundle.vae, test, step=0).tolist()}


def test_windows(robot_dataset: Any) -> np.ndarray:
    """The robot dataset's held-out windows (split 2); a dataset without them is refused."""
    test = robot_dataset.windows[robot_dataset.split == 2]
    if len(test) == 0:
        raise ValueError("the robot dataset has no test windows (split == 2)")
    return test


def comparison_vaes(robot_dataset: Any, compare_vae: Any, compare_steps: int, seed: int, progress: bool
                    ) -> tuple[dict[str, tuple[Any, bool]], list[dict[str, Any]]]:
    """({label: (vae, annealed)}, how each came to be) of the comparison VAEs: the caller's, or one trained (or
    loaded from the cache) with and one without the annealing."""
    if compare_vae is not None:
        return compare_vae, [{"anneal": None, "where": "given by the caller", "settings": {}}]
    models, comparison = {}, []
    for anneal in (True, False):
        vae, settings, where = comparison_vae(robot_dataset, anneal, compare_steps, seed, progress)
        models[f"{'annealed' if anneal else 'no annealing'}, {compare_steps} steps"] = (vae, anneal)
        comparison.append({"anneal": anneal, "where": where, "settings": settings})
    return models, comparison


def latent_studies(bundle: Any, compare: dict[str, tuple[Any, bool]], test: np.ndarray, trials: int, seed: int
                   ) -> dict[str, dict[str, Any]]:
    """Sections 2-3 for the bundle's VAE and each comparison VAE: {label: interpolation study, with its
    reconstruction MAE and schedule}."""
    annealed = vae_annealed(bundle)
    bundle_steps = (((bundle.metadata.get("training") or {}).get("vae") or {}).get("schedule") or {}).get("steps")
    models = {f"bundle VAE{f', {bundle_steps} steps' if bundle_steps else ''}": (bundle.vae, annealed),
              **{label: (getattr(v, "vae", v), a) for label, (v, a) in compare.items()}}
    studies: dict[str, dict[str, Any]] = {}
    for label, (model, anneal) in models.items():
        st = interpolation_study(model, trials, seed)
        st["reconstruction_mae_deg"] = float(vae_joint_mae_deg(model, test).mean())
        st["schedule"] = "cyclical sigmoid beta (annealing)" if anneal else "constant beta (no annealing)"
        studies[label] = st
    return studies
