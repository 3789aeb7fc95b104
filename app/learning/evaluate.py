"""`embody evaluate`: the Markdown evaluation report of a model bundle, with PNG figures.

What it measures (each section of report.md says how, on what data, with which settings):

1. VAE reconstruction MAE per joint (deg) on the robot dataset's held-out trajectories (its test split).
2. Smoothness of decoded latent interpolations: the largest joint step per interpolation step against the
   step of the straight joint-space line between the same decoded end points.
3. The paper's latent-feature / joint correlation heatmap: one latent vector fixed, `trials` others sampled
   from the prior, 100 interpolation steps each, every decoded joint correlated with every latent feature
   (Pearson over all trials and steps), for the bundle's VAE and for two VAEs trained here on the same short
   schedule, with and without the annealing (cached under data/, so only the first run trains them).
4. Mapper latent MAE on profile 1's held-out actions.
5. End-to-end error of the pipeline (and of the direct baseline): joint degrees, tool position (cm, through
   app.robots.kinematics) and orientation (cosine similarity of the tool's approach axes) on the held-out
   actions of profile 1 and on profiles 2-4, which the model never saw.
6. The VAE pipeline against the direct baseline on configurations absent from training: new random
   mimicable multi-joint actions (app.operator.actions.random_actions), mimicked by profile 1.
7. Correspondence sweeps (app.learning.sweeps) of the VAE pipeline and the baseline: does each mapped operator
   angle move its paired robot joint most, monotonically, without null-space wrist spin, inside the operator's
   comfortable ranges and at or beyond their edges; with issue 11's targets.
8. On request (app.learning.studies): the mapping's figures (sections 4-7 in brief) with mean and range over
   training seeds of the mapper and baseline (`--seeds N`, over the bundle's VAE) or over given bundles
   (`--bundles a b c`), and 9. as a function of demonstration time (`--data-efficiency [MINUTES ...]`).

The targets are stated with PASS/MISS and the margin; the runtime is in bench/RESULTS.md (evaluation). The two
comparison VAEs are trained the first time and cached.

    embody evaluate                                   # models/default.safetensors -> reports/evaluation/
    embody evaluate --bundle models/x.safetensors --out /tmp/eval --trials 2000
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.core.errors import DatasetError, EmbodyError
from app.core.paths import data_dir, models_dir
from app.learning.bundle import load_bundle, new_bundle, save_bundle
from app.learning.dataset_io import content_hash, same_dataset
from app.learning.fast_inference import FastPipeline
from app.learning.features import human_features
from app.learning.measures import STRAIGHT_WRIST_DEG, pipeline_errors, wrapped_deg
from app.learning.operator_dataset import build_operator_dataset
from app.learning.robot_dataset import (
    default_path,
    generate_robot_dataset,
    load_robot_dataset,
    save_robot_dataset,
)
from app.learning.studies import (
    DEMO_MINUTES,
    DEMO_STEPS,
    StudyData,
    bundle_pipelines,
    current_method,
    data_efficiency,
    efficiency_figure,
    efficiency_table,
    mapping_figures,
    seed_spread,
    spread,
    spread_table,
)
from app.learning.sweeps import N_POSES, SweepReport, correspondence_sweeps, sweep_table
from app.learning.train import VAETraining, train_vae, vae_joint_mae_deg
from app.learning.vae import encode_means, features_to_angles
from app.operator.actions import MULTI_SEED, random_actions
from app.operator.model import wrap_robot_deg
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics

INTERPOLATION_STEPS = 100  # the paper's
COMPARE_STEPS = 2000  # optimiser steps of each comparison VAE
NOVEL_ACTIONS = 20
DECODE_BATCH = 100_000


@dataclass(frozen=True)
class Target:
    """One of issue 3's targets: `measured` must be at most `limit`."""

    name: str
    measured: float
    limit: float
    unit: str

    @property
    def passed(self) -> bool:
        return bool(self.measured <= self.limit)

    def row(self) -> str:
        verdict = "PASS" if self.passed else "MISS"
        margin = self.limit - self.measured
        how = f"{abs(margin):.2f} {self.unit} {'under' if margin >= 0 else 'over'}"
        return f"| {self.name} | <= {self.limit:g} {self.unit} | {self.measured:.2f} {self.unit} | {verdict} ({how}) |"


# -- measurements ---------------------------------------------------------------------------------------------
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


def _moved(ds: Any, tolerance_deg: float = 2.0) -> np.ndarray:
    """(N,) bool: frames whose configuration is more than `tolerance_deg` (any joint) from their action's first."""
    first = {int(a): ds.q[np.argmax(ds.action_id == a)] for a in np.unique(ds.action_id)}
    start = np.stack([first[int(a)] for a in ds.action_id])
    return np.rad2deg(np.abs(ds.q - start)).max(axis=1) > tolerance_deg


# -- models -----------------------------------------------------------------------------------------------------
def _vae_annealed(bundle: Any) -> bool:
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


# -- figures ----------------------------------------------------------------------------------------------------
def _figures(out: Path, m: dict[str, Any], studies: dict[str, dict[str, Any]], novel_paths: dict[str, np.ndarray]
             ) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    joints = [f"J{i + 1}" for i in range(7)]

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.bar(joints, m["vae"]["joint_mae_deg"], color="tab:blue")
    ax.axhline(1.0, color="tab:green", ls="--", lw=1, label="target mean 1 deg")
    ax.axhline(2.0, color="tab:red", ls="--", lw=1, label="target worst 2 deg")
    ax.set_ylabel("MAE (deg)")
    ax.set_title("VAE reconstruction, held-out robot trajectories")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "vae_reconstruction.png", dpi=110)
    plt.close(fig)
    names.append("vae_reconstruction.png")

    fig, axes = plt.subplots(1, len(studies), figsize=(4.2 * len(studies), 4.2), squeeze=False)
    for ax, (label, st) in zip(axes[0], studies.items(), strict=True):
        c = st["correlation"]
        im = ax.imshow(c, cmap="coolwarm", vmin=-1, vmax=1, aspect="auto")
        for (i, j), v in np.ndenumerate(c):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=6)
        ax.set_xticks(range(7), joints)
        ax.set_yticks(range(c.shape[0]), [f"L{i + 1}" for i in range(c.shape[0])])
        ax.set_title(f"{label}\nselectivity {st['selectivity']:.2f}", fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="correlation")
    fig.savefig(out / "latent_correlation.png", dpi=110)
    plt.close(fig)
    names.append("latent_correlation.png")

    st = next(iter(studies.values()))
    decoded, straight = st["example"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for j in range(7):
        line, = ax.plot(decoded[:, j], label=joints[j])
        ax.plot(straight[:, j], ls=":", color=line.get_color())
    ax.set_xlabel("interpolation step")
    ax.set_ylabel("joint angle (deg)")
    ax.set_title("decoded latent interpolation (solid) vs straight joint line (dotted)", fontsize=9)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(out / "interpolation.png", dpi=110)
    plt.close(fig)
    names.append("interpolation.png")

    rows = m["end_to_end"]
    labels = list(rows)
    x = np.arange(len(labels))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for k, (key, color) in enumerate((("pipeline", "tab:green"), ("baseline", "tab:blue"))):
        jm = [rows[lab].get(key, {}).get("joint_mae_mean_deg", np.nan) for lab in labels]
        tc = [rows[lab].get(key, {}).get("tool_cm_median", np.nan) for lab in labels]
        a1.bar(x + (k - 0.5) * 0.38, jm, 0.38, label=key, color=color)
        a2.bar(x + (k - 0.5) * 0.38, tc, 0.38, label=key, color=color)
    a1.axhline(3.0, color="tab:red", ls="--", lw=1)
    a2.axhline(2.0, color="tab:red", ls="--", lw=1)
    for ax, ylabel in ((a1, "joint MAE (deg)"), (a2, "median tool error (cm)")):
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "end_to_end.png", dpi=110)
    plt.close(fig)
    names.append("end_to_end.png")

    if novel_paths:
        fig, ax = plt.subplots(figsize=(4.6, 4.2))
        for key, color in (("robot", "black"), ("pipeline", "tab:green"), ("baseline", "tab:blue")):
            if key in novel_paths:
                p = novel_paths[key]
                ax.plot(p[:, 0], p[:, 2], color=color, label=key)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("tool path on a configuration absent from training", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "novel_comparison.png", dpi=110)
        plt.close(fig)
        names.append("novel_comparison.png")
    return names


# -- the report -------------------------------------------------------------------------------------------------
def _fmt(v: Sequence[float]) -> str:
    return " | ".join(f"{x:.2f}" for x in v)


def _e2e_row(label: str, r: dict[str, Any]) -> str:
    return (f"| {label} | {r['frames']} | {_fmt(r['joint_mae_deg'])} | {r['roll_mae_deg']:.2f} | "
            f"{r['joint_mae_mean_deg']:.2f} | {r['joint_mae_mean_bent_wrist_deg']:.2f} | {r['tool_cm_median']:.2f} | {r['tool_cm_p95']:.2f} | "
            f"{r['cos_mean']:.3f} |")


def _report(m: dict[str, Any], targets: list[Target], figures: list[str]) -> str:
    v = m["vae"]
    head = ("| frames | J1 | J2 | J3 | J4 | J5 | J6 | J7 | J5+J7 | mean (deg) | mean, bent wrist | tool median (cm) | "
            "tool p95 (cm) | cos sim |")
    e2e_head = f"| data {head}\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    lines = [
        "# Evaluation report",
        "",
        f"Bundle `{m['bundle']['id']}` ({m['bundle']['path']}), written by `{m['command']}` in "
        f"{m['seconds']:.0f} s on {m['machine']}. Seed {m['seed']}.",
        "",
        "## Targets (issue 3)",
        "",
        "| target | limit | measured | verdict |",
        "|---|---|---|---|",
        *[t.row() for t in targets],
        "",
        "## 1. VAE reconstruction on held-out robot trajectories",
        "",
        f"Robot dataset test split: {v['windows']} windows [2, 14] from {v['trajectories']} trajectories never "
        f"used in training (dataset {m['robot_dataset']['hash'][:12]}; the bundle's VAE was trained on "
        f"{m['robot_dataset']['bundle_hash'][:12] or 'an unrecorded dataset'}"
        f"{'' if m['robot_dataset']['matches'] else ' - NOT this dataset: the split may not be held out'}). "
        "Encoder mean -> decoder -> atan2, |error| wrapped to 180 deg.",
        "",
        "| | J1 | J2 | J3 | J4 | J5 | J6 | J7 | mean | worst |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| both steps (deg) | {_fmt(v['joint_mae_deg'])} | {np.mean(v['joint_mae_deg']):.2f} | "
        f"{np.max(v['joint_mae_deg']):.2f} |",
        f"| step 0, the command (deg) | {_fmt(v['step0_mae_deg'])} | {np.mean(v['step0_mae_deg']):.2f} | "
        f"{np.max(v['step0_mae_deg']):.2f} |",
        "",
        "![VAE reconstruction](vae_reconstruction.png)",
        "",
        "## 2. Smoothness of decoded latent interpolations",
        "",
        f"{m['interpolation']['trials']} trials of {INTERPOLATION_STEPS} steps from one fixed prior sample to a "
        "new one each; the decoded command step's joints (deg). Largest joint step per interpolation step, "
        "against the largest step of the straight joint-space line between the same two decoded end points.",
        "",
        "| model | max step median (deg) | p95 | worst | straight-line step median | ratio median | ratio p95 | "
        "trials with a step > 10 deg |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, st in m["studies"].items():
        ms = st["max_step_deg"]
        lines.append(f"| {label} | {ms['median']:.2f} | {ms['p95']:.2f} | {ms['max']:.2f} | "
                     f"{st['straight_step_deg_median']:.2f} | {st['ratio']['median']:.2f} | "
                     f"{st['ratio']['p95']:.2f} | {100 * st['jumps_over_10deg']:.1f} % |")
    lines += [
        "",
        "![interpolation](interpolation.png)",
        "",
        "## 3. Latent-feature / joint correlation",
        "",
        "Pearson correlation of each latent feature with each decoded joint over all trials and steps of "
        "section 2 (one start vector fixed, the paper's protocol). Selectivity: for each joint the largest "
        "|correlation| over the latent features, averaged over joints (higher: each joint has its own feature); "
        "spread: the mean |correlation| of the whole matrix.",
        "",
        "| model | schedule | selectivity | spread | its reconstruction MAE (deg) |",
        "|---|---|---|---|---|",
    ]
    for label, st in m["studies"].items():
        lines.append(f"| {label} | {st['schedule']} | {st['selectivity']:.3f} | {st['spread']:.3f} | "
                     f"{st['reconstruction_mae_deg']:.2f} |")
    lines += [
        "",
        *[f"Comparison VAE ({ {True: 'annealed', False: 'no annealing'}.get(c['anneal'], 'given') }): "
          f"{c['where']}; settings {json.dumps(c['settings'])}." for c in m["comparison"]],
        "",
        "![latent correlation](latent_correlation.png)",
        "",
        "## 4. Mapper latent MAE",
        "",
    ]
    if m.get("mapper_latent_mae"):
        ml = m["mapper_latent_mae"]
        lines += [f"Profile 1, held-out actions ({ml['frames']} frames): mean {ml['mean']:.4f} "
                  f"(per latent: {', '.join(f'{x:.3f}' for x in ml['per_latent'])}); on its training actions: "
                  f"{ml['train_mean']:.4f}.", ""]
    else:
        lines += ["The bundle has no mapper.", ""]
    lines += [
        "## 5. End-to-end: operator angles -> mapper -> decoder step 0 -> robot joints",
        "",
        "Against the robot configuration each pair was recorded with. Tool position through the Gen3 "
        "kinematics; orientation as the cosine similarity of the tool's approach (z) axes. Profile 1 trained "
        "the mapper (its held-out actions are the test rows); profiles 2-4 never took part. 'Mean, bent wrist': "
        f"the joint MAE without the frames whose wrist is straight (|J6| < {STRAIGHT_WRIST_DEG:g} deg), where J5 "
        "and J7 are coaxial and the operator's angles cannot say how the robot splits their sum "
        "(docs/operator_model.md): there a J5/J7 error that keeps their sum moves neither the tool nor its "
        "orientation. J5+J7: the error of that sum (the forearm's roll, which the operator's pronation shows).",
        "",
        *([] if m.get("operator_dataset", {}).get("matches", True) else [
            f"Note: the bundle's mapper was trained on operator pairs {m['operator_dataset']['bundle_hash'][:12]}, "
            f"not on the pairs this code builds ({m['operator_dataset']['hash'][:12]}): the action set or its "
            "generation changed since. The test actions are still never trained on (held out by action), but "
            "retrain the bundle (`embody train default`) to evaluate the current data.", ""]),
        "**VAE pipeline**",
        "",
        e2e_head,
        *[_e2e_row(label, r["pipeline"]) for label, r in m["end_to_end"].items() if "pipeline" in r],
        "",
        "**Direct baseline** (same network predicting the 14 robot values)",
        "",
        e2e_head,
        *[_e2e_row(label, r["baseline"]) for label, r in m["end_to_end"].items() if "baseline" in r],
        "",
        "![end to end](end_to_end.png)",
        "",
        "## 6. Configurations absent from training: VAE pipeline vs direct baseline",
        "",
    ]
    nv = m.get("novel")
    if nv:
        lines += [
            f"{nv['actions']} new random mimicable multi-joint actions (seed {nv['seed']}), mimicked by profile 1: "
            f"{nv['pipeline']['frames']} frames. Away from their start poses, their nearest profile-1 training "
            f"configuration is a median {nv['nn_deg_median']:.1f} deg away in joint space (Euclidean over the 7 "
            f"joints; the held-out test actions: {nv['test_nn_deg_median']:.1f} deg).",
            "",
            e2e_head,
            _e2e_row("pipeline", nv["pipeline"]),
            *([_e2e_row("baseline", nv["baseline"])] if "baseline" in nv else []),
            "",
            "![novel](novel_comparison.png)",
            "",
        ]
    sw = m.get("sweeps")
    if sw:
        lines += [
            "## 7. Correspondence sweeps",
            "",
            f"Each mapped operator angle swept by +-{sw['span_deg']:g} deg ({sw['steps']} points, the other 11 angles "
            f"held) from {sw['n_poses']} random base poses per angle and set (seed {sw['seed']}; the same sweeps for "
            "both pipelines). *Inside*: every frame inside the operator's comfortable ranges (the training ranges "
            "through the nominal correspondence), at least 3 motions 10 deg or more from rest; wrist flexion from "
            "bent wrists held near the flexion plane. *Edge*: the swept motion starts from 5 deg inside one end of "
            "its comfortable range to 30 deg beyond it, each other motion at or beyond an edge with probability 1/3 "
            "(the wrist half of the time straight). *Dominant*: the paired joint's path length is the largest of "
            "the seven; *monotonic*: it moves against its net direction by at most 0.25 deg in total; "
            "*direction*: its net change has the nominal correspondence's sign; *spin*: the part of the J5 and J7 "
            "changes that cancels in J5+J7, summed over the sweep's steps (deg per 30 deg sweep; not a target for "
            "wrist flexion, where the correspondence turns J5 against J7). Definitions: app/learning/sweeps.py.",
            "",
            sweep_table(sw["reports"]),
            "",
            *[f"{label}: {sum(c.passed for c in r.checks())} of {len(r.checks())} sweep targets met."
              for label, r in sw["reports"].items()],
            "",
        ]
    for sp in m.get("spread", []):
        lines += [f"## 8. Spread over {sp['what']}", "", sp["note"], "", spread_table(sp["aggregate"], sp["runs"]), ""]
    de = m.get("data_efficiency")
    if de:
        lines += [
            "## 9. Data efficiency: the figures against demonstration time",
            "",
            f"{de['note']} Seed {de['seed']}, one run per length.",
            "",
            efficiency_table(de["rows"]),
            "",
            "![data efficiency](data_efficiency.png)",
            "",
        ]
    lines += ["## Figures", "", *[f"- [{f}]({f})" for f in figures], ""]
    return "\n".join(lines)


def _strip(x: Any) -> Any:
    """JSON-safe copy of the metrics (arrays to lists, example trajectories dropped)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k != "example"}
    if isinstance(x, np.ndarray):
        return x.round(6).tolist()
    if isinstance(x, list | tuple):
        return [_strip(v) for v in x]
    if isinstance(x, np.floating | np.integer):
        return x.item()
    if isinstance(x, SweepReport):
        return x.to_dict()
    return x


# -- the whole evaluation -----------------------------------------------------------------------------------------
def evaluate(bundle_path: Path | str, out_dir: Path | str, *, trials: int = 10000, seed: int = 0,
             robot_dataset: Any = None, compare_vae: Any = None, compare_steps: int = COMPARE_STEPS,
             profiles: Sequence[int] = (1, 2, 3, 4), actions: Sequence[Any] | None = None,
             novel: int = NOVEL_ACTIONS, sweep_poses: int = N_POSES, seeds: int = 0, seed_steps: int | None = None,
             bundles: Sequence[Path | str] = (), demo_minutes: Sequence[float] = (), demo_steps: int = DEMO_STEPS,
             progress: bool = True,
             command: str = "embody evaluate") -> dict[str, Any]:
    """Measure everything in the module docstring, write report.md, metrics.json and the PNGs to `out_dir`.

    `robot_dataset`: a RobotDataset or a path (default data/robot_trajectories.safetensors). `compare_vae`:
    `{label: (vae, annealed)}` of further VAEs for sections 2-3 (default: one with and one without annealing,
    trained for `compare_steps` steps each and cached). `actions`: the
    operator actions to play (default all 86; tests pass a few). `sweep_poses`: base poses per angle and set of
    the correspondence sweeps (0: no sweeps). `seeds`: retrain the mapper and baseline over the bundle's VAE with
    seeds 0..seeds-1 (`seed_steps` optimiser steps each; None: the method's default schedule) and report the
    spread (section 8); `bundles`: the spread over these bundles (section 8);
    `demo_minutes`: the data-efficiency study at these demonstration lengths, each run trained for `demo_steps`
    optimiser steps (section 9). Returns the metrics
    (also in metrics.json).
    """
    if trials < 2:
        raise ValueError(f"trials must be at least 2, got {trials}")
    start = time.perf_counter()
    bundle = load_bundle(bundle_path)
    kin = Kinematics(get_robot(bundle.robot or "gen3"))
    if robot_dataset is None or isinstance(robot_dataset, str | Path):
        robot_dataset = load_robot_dataset(robot_dataset)
    out = Path(out_dir)  # made once the inputs loaded: a refused bundle or dataset leaves nothing behind
    out.mkdir(parents=True, exist_ok=True)
    m: dict[str, Any] = {"bundle": {"id": bundle.id, "path": str(bundle_path)}, "seed": seed, "command": command,
                         "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                                    f"{torch.get_num_threads()} torch threads"}
    bundle_hash = str((bundle.metadata.get("dataset_hashes") or {}).get("robot", ""))
    recorded = bundle.metadata.get("dataset_fingerprints") or {}
    m["robot_dataset"] = {"hash": robot_dataset.content_hash, "bundle_hash": bundle_hash,
                          "matches": bundle_hash == "" or same_dataset(robot_dataset.arrays(), bundle_hash,
                                                                       recorded.get("robot"))}

    # 1. reconstruction
    test = robot_dataset.windows[robot_dataset.split == 2]
    if len(test) == 0:
        raise ValueError("the robot dataset has no test windows (split == 2)")
    m["vae"] = {"windows": int(len(test)), "trajectories": int(np.sum(robot_dataset.trajectory_split() == 2)),
                "joint_mae_deg": vae_joint_mae_deg(bundle.vae, test).tolist(),
                "step0_mae_deg": vae_joint_mae_deg(bundle.vae, test, step=0).tolist()}

    # 2./3. interpolation and correlation: the bundle's VAE and the comparison VAEs
    annealed = _vae_annealed(bundle)
    m["comparison"] = []
    if compare_vae is None:
        compare_vae = {}
        for anneal in (True, False):
            vae, settings, where = comparison_vae(robot_dataset, anneal, compare_steps, seed, progress)
            compare_vae[f"{'annealed' if anneal else 'no annealing'}, {compare_steps} steps"] = (vae, anneal)
            m["comparison"].append({"anneal": anneal, "where": where, "settings": settings})
    else:
        m["comparison"].append({"anneal": None, "where": "given by the caller", "settings": {}})
    studies: dict[str, dict[str, Any]] = {}
    bundle_steps = (((bundle.metadata.get("training") or {}).get("vae") or {}).get("schedule") or {}).get("steps")
    models = {f"bundle VAE{f', {bundle_steps} steps' if bundle_steps else ''}": (bundle.vae, annealed),
              **{label: (getattr(v, "vae", v), a) for label, (v, a) in compare_vae.items()}}
    for label, (model, anneal) in models.items():
        st = interpolation_study(model, trials, seed)
        st["reconstruction_mae_deg"] = float(vae_joint_mae_deg(model, test).mean())
        st["schedule"] = "cyclical sigmoid beta (annealing)" if anneal else "constant beta (no annealing)"
        studies[label] = st
    m["studies"] = studies
    m["interpolation"] = {"trials": trials}

    # 4./5. operator data: profile 1's held-out actions, profiles 2-4
    pipe = FastPipeline(bundle) if bundle.mapper is not None else None
    base = FastPipeline(bundle, use_baseline=True) if bundle.baseline is not None else None
    m["end_to_end"] = {}
    p1_train_q = None
    p1_test_q = None
    built: dict[int, Any] = {}
    novel_ds = None
    for profile in profiles:
        ds = build_operator_dataset(profile=profile, seed=seed, progress=progress,
                                    actions=None if actions is None else tuple(actions),
                                    vae=bundle if profile == 1 else None)
        built[profile] = ds
        test_mask = ds.split == 2
        if profile == 1:
            trained_on = str((bundle.metadata.get("dataset_hashes") or {}).get("operator_profile1", ""))
            m["operator_dataset"] = {"hash": content_hash(ds.arrays()), "bundle_hash": trained_on}
            m["operator_dataset"]["matches"] = trained_on == "" or same_dataset(
                ds.arrays(), trained_on, recorded.get("operator_profile1"))
            p1_train_q, p1_test_q = ds.q[ds.split == 0], ds.q[test_mask & _moved(ds)]
            if bundle.mapper is not None and test_mask.any():
                per = mapper_latent_mae(bundle, ds.angles[test_mask], ds.windows[test_mask])
                train_mask = ds.split == 0
                train_mean = float(mapper_latent_mae(bundle, ds.angles[train_mask], ds.windows[train_mask]).mean()
                                   ) if train_mask.any() else float("nan")
                m["mapper_latent_mae"] = {"frames": int(test_mask.sum()), "mean": float(per.mean()),
                                          "per_latent": per.tolist(), "train_mean": train_mean}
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
            m["end_to_end"][f"profile {profile}, {name}"] = row

    # 6. configurations absent from training
    novel_paths: dict[str, np.ndarray] = {}
    if novel > 0 and 1 in profiles and (pipe is not None or base is not None):
        novel_seed = seed + 1000 if seed + 1000 != MULTI_SEED else seed + 1001
        acts = random_actions(novel, novel_seed)
        ds = build_operator_dataset(profile=1, seed=seed, progress=progress, actions=acts)
        novel_ds = ds
        q_true = ds.q.astype(np.float64)
        nv: dict[str, Any] = {"actions": novel, "seed": novel_seed}
        from scipy.spatial import cKDTree

        tree = cKDTree(np.rad2deg(p1_train_q)) if p1_train_q is not None and len(p1_train_q) else None

        def nn_median(q: np.ndarray | None) -> float:
            """Median distance (deg) to the nearest training configuration, over the frames that have left the
            action's start pose (the neutral poses at rest are shared by many actions)."""
            if tree is None or q is None or len(q) == 0:
                return float("nan")
            return float(np.median(tree.query(np.rad2deg(q))[0]))

        nv["nn_deg_median"] = nn_median(q_true[_moved(ds)])
        nv["test_nn_deg_median"] = nn_median(p1_test_q)
        first = ds.action_id == ds.action_id[0]
        novel_paths["robot"] = np.array([kin.tool_position(q) for q in q_true[first]])
        for key, net in (("pipeline", pipe), ("baseline", base)):
            if net is not None:
                q_hat = net.batch(ds.angles)
                nv[key] = pipeline_errors(kin, q_true, q_hat)
                novel_paths[key] = np.array([kin.tool_position(q) for q in q_hat[first]])
        m["novel"] = nv

    # 7. correspondence sweeps
    if sweep_poses > 0:
        reports = bundle_sweeps(bundle, seed=seed, n_poses=sweep_poses)
        if reports:
            first = next(iter(reports.values()))
            m["sweeps"] = {"seed": seed, "n_poses": sweep_poses, "span_deg": first.span_deg, "steps": first.steps,
                           "reports": reports}

    # 8./9. studies over seeds, bundles and demonstration time
    if seeds > 0 or bundles or demo_minutes:
        if 1 in built and novel_ds is not None:
            data = StudyData(p1=built[1], others={p: d for p, d in built.items() if p != 1}, novel=novel_ds,
                             seed=seed)
        else:
            data = StudyData.build(seed=seed, actions=actions, novel=max(novel, 1), progress=progress)
        m["spread"] = []
        say = (lambda text: print(text, file=sys.stderr)) if progress else None
        if seeds > 0:
            runs = seed_spread(current_method(bundle.vae, steps=seed_steps), range(seeds), data, sweep_poses=sweep_poses,
                               progress=say)
            m["spread"].append({
                "what": f"{seeds} training seeds of the mapper and baseline", "runs": seeds,
                "note": f"The mapper and the baseline retrained with seeds 0..{seeds - 1} (the current method, "
                        f"{'its default schedule' if seed_steps is None else f'{seed_steps} optimiser steps'}) on "
                        "profile 1's pairs over this bundle's VAE: the VAE (10 min to train) "
                        "is the same in every run, so sections 1-3 have no spread here.",
                "aggregate": spread(runs), "runs_figures": runs})
        if bundles:
            runs = [mapping_figures(bundle_pipelines(load_bundle(b)), data, sweep_poses=sweep_poses) for b in bundles]
            m["spread"].append({
                "what": f"{len(bundles)} bundles", "runs": len(bundles),
                "note": "Bundles " + ", ".join(f"`{b}`" for b in bundles) + " measured on the same data.",
                "aggregate": spread(runs), "runs_figures": runs})
        if demo_minutes:
            rows = data_efficiency(current_method(bundle.vae, steps=demo_steps), data, demo_minutes, seed=seed,
                                   sweep_poses=sweep_poses, progress=say)
            m["data_efficiency"] = {
                "seed": seed, "rows": rows,
                "note": f"The current method's mapper and baseline trained over this bundle's VAE on the first M "
                        f"minutes of one seeded demonstration order (profile 1's training actions of the 86, then "
                        f"further random mimicable multi-joint actions; app/learning/studies.py), each for "
                        f"{demo_steps} optimiser steps; held-out: profile 1's test actions, novel: section 6's."}
            efficiency_figure(rows, out / "data_efficiency.png")

    # The VAE targets on the whole window (what the VAE reconstructs) and on its command step (what drives the
    # robot); both are stated so neither hides the other.
    targets = [
        Target("VAE reconstruction (window), mean joint MAE", float(np.mean(m["vae"]["joint_mae_deg"])), 1.0, "deg"),
        Target("VAE reconstruction (window), worst joint", float(np.max(m["vae"]["joint_mae_deg"])), 2.0, "deg"),
        Target("VAE reconstruction (command step), mean joint MAE", float(np.mean(m["vae"]["step0_mae_deg"])), 1.0,
               "deg"),
        Target("VAE reconstruction (command step), worst joint", float(np.max(m["vae"]["step0_mae_deg"])), 2.0,
               "deg"),
    ]
    p1 = m["end_to_end"].get("profile 1, test actions", {}).get("pipeline")
    if p1:
        targets += [Target("pipeline, profile 1 held-out joint MAE", p1["joint_mae_mean_deg"], 3.0, "deg"),
                    Target("pipeline, profile 1 held-out median tool error", p1["tool_cm_median"], 2.0, "cm")]
    m["targets"] = [{"name": t.name, "measured": t.measured, "limit": t.limit, "unit": t.unit, "passed": t.passed}
                    for t in targets]
    m["seconds"] = time.perf_counter() - start
    figures = _figures(out, m, studies, novel_paths) + (["data_efficiency.png"] if m.get("data_efficiency") else [])
    (out / "report.md").write_text(_report(m, targets, figures))
    (out / "metrics.json").write_text(json.dumps(_strip(m), indent=1))
    m["figures"] = figures
    return m


def robot_dataset_for_cli(build: bool) -> Any:
    """The default robot dataset; when it is missing, built here with one line saying so (`build`) or an
    `EmbodyError` naming the command that builds it."""

    path = default_path()
    if not path.exists():
        if not build:
            raise DatasetError(f"the robot dataset {path} is missing: build it with `embody dataset robot` "
                               "(or run without --no-build to build it here)")
        print(f"the robot dataset {path} is missing: building it now (embody dataset robot)", file=sys.stderr)
        arrays, meta = generate_robot_dataset(progress=False)
        save_robot_dataset(arrays, meta, path)
    try:
        return load_robot_dataset(path)
    except DatasetError as exc:
        raise DatasetError(f"{exc}; rebuild it with `embody dataset robot`") from None


def cli_main(args: argparse.Namespace) -> int:
    """`embody evaluate`: write the report, print where and the target verdicts. A missing or unreadable bundle
    or dataset is one line on stderr and exit status 2."""

    # One thread: these networks are tiny, and on a shared 2-core machine two threads ran the comparison VAEs'
    # training 2.5x slower (2000 steps: 39 s on one thread, 98 s on two, measured side by side under load).
    torch.set_num_threads(1)
    bundles = [Path(b) for b in (getattr(args, "bundles", None) or [])]
    bundle = Path(args.bundle) if args.bundle else (bundles[0] if bundles else models_dir() / "default.safetensors")
    minutes = getattr(args, "data_efficiency", None)
    command = " ".join(["embody evaluate", *sys.argv[2:]]) if len(sys.argv) > 1 else "embody evaluate"
    try:
        for b in [bundle, *bundles]:
            load_bundle(b)  # refuse a bad bundle before any work
        robot_ds = robot_dataset_for_cli(build=not getattr(args, "no_build", False))
        m = evaluate(bundle, args.out, trials=args.trials, seed=args.seed, robot_dataset=robot_ds, command=command,
                     sweep_poses=getattr(args, "sweep_poses", N_POSES), seeds=getattr(args, "seeds", 0),
                     bundles=bundles, demo_minutes=(tuple(minutes) or DEMO_MINUTES) if minutes is not None else ())
    except (EmbodyError, ValueError, OSError) as exc:
        print(f"embody evaluate: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {Path(args.out) / 'report.md'} ({len(m['figures'])} figures) in {m['seconds']:.0f} s")
    for t in m["targets"]:
        print(f"  {'PASS' if t['passed'] else 'MISS'}  {t['name']}: {t['measured']:.2f} {t['unit']} "
              f"(limit {t['limit']:g})")
    for label, rep in (m.get("sweeps") or {}).get("reports", {}).items():
        checks = rep.checks()
        print(f"  {'PASS' if rep.passed else 'MISS'}  correspondence sweeps, {label}: "
              f"{sum(c.passed for c in checks)} of {len(checks)} targets met")
    return 0
