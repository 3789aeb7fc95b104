"""Sections 4-7 of the evaluation: the mapping, measured on simulated operators.

4. the mapper's latent MAE on profile 1's held-out actions; 5. the end-to-end error of the VAE pipeline and the
direct baseline on profile 1's held-out actions and on profiles 2-4; 6. both on configurations absent from
training (new random mimicable multi-joint actions); 7. the correspondence sweeps of both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from app.learning.dataset_io import content_hash, same_dataset
from app.learning.fast_inference import FastPipeline
from app.learning.features import human_features
from app.learning.measures import pipeline_errors
from app.learning.operator_dataset import build_operator_dataset
from app.learning.sweeps import N_POSES, SweepReport, correspondence_sweeps
from app.learning.vae import encode_means
from app.operator.actions import MULTI_SEED, random_actions

NOVEL_ACTIONS = 20


def moved(ds: Any, tolerance_deg: float = 2.0) -> np.ndarray:
    """(N,) bool: frames whose configuration is more than `tolerance_deg` (any joint) from their action's first."""
    first = {int(a): ds.q[np.argmax(ds.action_id == a)] for a in np.unique(ds.action_id)}
    start = np.stack([first[int(a)] for a in ds.action_id])
    return np.rad2deg(np.abs(ds.q - start)).max(axis=1) > tolerance_deg



@torch.no_grad()
def mapper_latent_mae(bundle: Any, angles: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Per-latent |mapper(angles) - encoder mean(windows)|, (latent,)."""
    bundle.mapper.eval()
    z = encode_means(bundle.vae, windows)
    z_hat = bundle.mapper(torch.from_numpy(human_features(angles).astype(np.float32))).numpy()
    return np.abs(z_hat - z).mean(0)


def bundle_sweeps(bundle: Any, seed: int = 0, n_poses: int = N_POSES) -> dict[str, SweepReport]:
    """Correspondence sweeps of a bundle's VAE pipeline and direct baseline (those it has), same base poses."""
    out = {}
    for label, use_baseline, net in (("VAE pipeline", False, bundle.mapper), ("baseline", True, bundle.baseline)):
        if net is not None:
            out[label] = correspondence_sweeps(FastPipeline(bundle, use_baseline=use_baseline).batch, seed=seed,
                                               n_poses=n_poses, label=label)
    return out



def pipelines(bundle: Any) -> tuple[FastPipeline | None, FastPipeline | None]:
    """(VAE pipeline, direct baseline) of a bundle as served, None for a network it does not have."""
    pipe = FastPipeline(bundle) if bundle.mapper is not None else None
    base = FastPipeline(bundle, use_baseline=True) if bundle.baseline is not None else None
    return pipe, base


def operator_sections(bundle: Any, kin: Any, profiles: Sequence[int], actions: Sequence[Any] | None, seed: int,
                      progress: bool) -> tuple[dict[str, Any], dict[int, Any]]:
    """Sections 4-5: ({"end_to_end": {row label: {"pipeline"/"baseline": errors}}, "operator_dataset": profile
    1's pairs against the bundle's, "mapper_latent_mae": ...}, {profile: the operator dataset played})."""
    pipe, base = pipelines(bundle)
    recorded = bundle.metadata.get("dataset_fingerprints") or {}
    out: dict[str, Any] = {"end_to_end": {}}
    built: dict[int, Any] = {}
    for profile in profiles:
        ds = build_operator_dataset(profile=profile, seed=seed, progress=progress,
                                    actions=None if actions is None else tuple(actions),
                                    vae=bundle if profile == 1 else None)
        built[profile] = ds
        test_mask = ds.split == 2
        if profile == 1:
            trained_on = str((bundle.metadata.get("dataset_hashes") or {}).get("operator_profile1", ""))
            out["operator_dataset"] = {"hash": content_hash(ds.arrays()), "bundle_hash": trained_on}
            out["operator_dataset"]["matches"] = trained_on == "" or same_dataset(
                ds.arrays(), trained_on, recorded.get("operator_profile1"))
            if bundle.mapper is not None and test_mask.any():
                out["mapper_latent_mae"] = _latent_mae_record(bundle, ds)
        selections = [("test actions", test_mask)] + ([("all actions", np.ones(len(ds), bool))] if profile != 1 else [])
        for name, mask in selections:
            if not mask.any():
                continue
            row: dict[str, Any] = {}
            q_true = ds.q[mask].astype(np.float64)
            if pipe is not None:
                row["pipeline"] = pipeline_errors(kin, q_true, pipe.batch(ds.angles[mask]))
            if base is not None:
                row["baseline"] = pipeline_errors(kin, q_true, base.batch(ds.angles[mask]))
            out["end_to_end"][f"profile {profile}, {name}"] = row
    return out, built


def _latent_mae_record(bundle: Any, ds: Any) -> dict[str, Any]:
    """Section 4: the mapper's latent MAE on the held-out actions (per latent) and on its training actions."""
    test_mask, train_mask = ds.split == 2, ds.split == 0
    per = mapper_latent_mae(bundle, ds.angles[test_mask], ds.windows[test_mask])
    train_mean = float(mapper_latent_mae(bundle, ds.angles[train_mask], ds.windows[train_mask]).mean()
                       ) if train_mask.any() else float("nan")
    return {"frames": int(test_mask.sum()), "mean": float(per.mean()), "per_latent": per.tolist(),
            "train_mean": train_mean}


def novel_seed(seed: int) -> int:
    """The seed of section 6's random actions (never the seed of the extra demonstrations)."""
    return seed + 1000 if seed + 1000 != MULTI_SEED else seed + 1001


def novel_section(bundle: Any, kin: Any, p1: Any, novel: int, seed: int, progress: bool
                  ) -> tuple[dict[str, Any], dict[str, np.ndarray], Any]:
    """Section 6: (figures, the first action's tool paths {"robot"/"pipeline"/"baseline": (T, 3)}, the dataset)
    of `novel` new random actions mimicked by profile 1; `p1` is profile 1's dataset of the 86 actions (its
    training and test configurations are what "absent from training" is measured against)."""
    from scipy.spatial import cKDTree

    pipe, base = pipelines(bundle)
    p1_train_q, p1_test_q = p1.q[p1.split == 0], p1.q[(p1.split == 2) & moved(p1)]
    acts = random_actions(novel, novel_seed(seed))
    ds = build_operator_dataset(profile=1, seed=seed, progress=progress, actions=acts)
    q_true = ds.q.astype(np.float64)
    nv: dict[str, Any] = {"actions": novel, "seed": novel_seed(seed)}
    tree = cKDTree(np.rad2deg(p1_train_q)) if len(p1_train_q) else None

    def nn_median(q: np.ndarray) -> float:
        """Median distance (deg) to the nearest training configuration, over the frames that have left the
        action's start pose (the neutral poses at rest are shared by many actions)."""
        if tree is None or len(q) == 0:
            return float("nan")
        return float(np.median(tree.query(np.rad2deg(q))[0]))

    nv["nn_deg_median"] = nn_median(q_true[moved(ds)])
    nv["test_nn_deg_median"] = nn_median(p1_test_q)
    first = ds.action_id == ds.action_id[0]
    paths = {"robot": np.array([kin.tool_position(q) for q in q_true[first]])}
    for key, net in (("pipeline", pipe), ("baseline", base)):
        if net is not None:
            q_hat = net.batch(ds.angles)
            nv[key] = pipeline_errors(kin, q_true, q_hat)
            paths[key] = np.array([kin.tool_position(q) for q in q_hat[first]])
    return nv, paths, ds


def sweeps_section(bundle: Any, seed: int, sweep_poses: int) -> dict[str, Any] | None:
    """Section 7: the correspondence sweeps of both pipelines, or None when the bundle has neither."""
    reports = bundle_sweeps(bundle, seed=seed, n_poses=sweep_poses)
    if not reports:
        return None
    first = next(iter(reports.values()))
    return {"seed": seed, "n_poses": sweep_poses, "span_deg": first.span_deg, "steps": first.steps,
            "reports": reports}
