"""The evaluation report's PNG figures, one function each; `figures` writes those the metrics have data for."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

JOINTS = [f"J{i + 1}" for i in range(7)]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figures(out: Path, m: dict[str, Any], studies: dict[str, dict[str, Any]], novel_paths: dict[str, np.ndarray]
            ) -> list[str]:
    """Write the figures of sections 1-3, 5, 6 and 8 into `out`; their file names, in report order."""
    names = [reconstruction_figure(out, m["vae"]), correlation_figure(out, studies),
             interpolation_figure(out, next(iter(studies.values()))), end_to_end_figure(out, m["end_to_end"])]
    if novel_paths:
        names.append(novel_figure(out, novel_paths))
    if (m.get("reachability") or {}).get("pipelines"):
        names.append(reachability_figure(out, m["reachability"]))
    return names


def reconstruction_figure(out: Path, vae: dict[str, Any]) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.bar(JOINTS, vae["joint_mae_deg"], color="tab:blue")
    ax.axhline(1.0, color="tab:green", ls="--", lw=1, label="target mean 1 deg")
    ax.axhline(2.0, color="tab:red", ls="--", lw=1, label="target worst 2 deg")
    ax.set_ylabel("MAE (deg)")
    ax.set_title("VAE reconstruction, held-out robot trajectories")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "vae_reconstruction.png", dpi=110)
    plt.close(fig)
    return "vae_reconstruction.png"


def correlation_figure(out: Path, studies: dict[str, dict[str, Any]]) -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(studies), figsize=(4.2 * len(studies), 4.2), squeeze=False)
    for ax, (label, st) in zip(axes[0], studies.items(), strict=True):
        c = st["correlation"]
        im = ax.imshow(c, cmap="coolwarm", vmin=-1, vmax=1, aspect="auto")
        for (i, j), v in np.ndenumerate(c):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=6)
        ax.set_xticks(range(7), JOINTS)
        ax.set_yticks(range(c.shape[0]), [f"L{i + 1}" for i in range(c.shape[0])])
        ax.set_title(f"{label}\nselectivity {st['selectivity']:.2f}", fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="correlation")
    fig.savefig(out / "latent_correlation.png", dpi=110)
    plt.close(fig)
    return "latent_correlation.png"


def interpolation_figure(out: Path, study: dict[str, Any]) -> str:
    plt = _pyplot()
    decoded, straight = study["example"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for j in range(7):
        line, = ax.plot(decoded[:, j], label=JOINTS[j])
        ax.plot(straight[:, j], ls=":", color=line.get_color())
    ax.set_xlabel("interpolation step")
    ax.set_ylabel("joint angle (deg)")
    ax.set_title("decoded latent interpolation (solid) vs straight joint line (dotted)", fontsize=9)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(out / "interpolation.png", dpi=110)
    plt.close(fig)
    return "interpolation.png"


def end_to_end_figure(out: Path, rows: dict[str, dict[str, Any]]) -> str:
    plt = _pyplot()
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
    return "end_to_end.png"


def novel_figure(out: Path, paths: dict[str, np.ndarray]) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    for key, color in (("robot", "black"), ("pipeline", "tab:green"), ("baseline", "tab:blue")):
        if key in paths:
            p = paths[key]
            ax.plot(p[:, 0], p[:, 2], color=color, label=key)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("tool path on a configuration absent from training", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "novel_comparison.png", dpi=110)
    plt.close(fig)
    return "novel_comparison.png"


def reachability_figure(out: Path, rc: dict[str, Any]) -> str:
    """Section 8: the distributions of the best position error and axis angle over the held-out targets, and
    the wider set's shares by the approach axis' elevation."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    colors = {"VAE pipeline": "tab:green", "baseline": "tab:blue"}
    for label, r in rc["pipelines"].items():
        for ax, key in ((axes[0], "axis_cm"), (axes[1], "axis_deg")):
            v = np.sort(np.maximum(np.asarray(r[key], float), 1e-4))
            ax.plot(v, np.arange(1, len(v) + 1) / len(v), color=colors.get(label), label=label)
    axes[0].axvline(rc["position_cm"], color="tab:red", ls="--", lw=1)
    axes[1].axvline(np.degrees(np.arccos(rc["cosine"])), color="tab:red", ls="--", lw=1)
    for ax, xlabel in ((axes[0], "best position error (cm)"), (axes[1], "its tool-axis angle (deg)")):
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("share of held-out targets")
        ax.legend(fontsize=8)
    wide = rc.get("wide") or {}
    if wide:
        labels = list(wide)
        bins = [row["bin"] for row in wide[labels[0]]["breakdown"]["approach elevation"]]
        x = np.arange(len(bins))
        for k, label in enumerate(labels):
            shares = [100 * row["reached_axis"] for row in wide[label]["breakdown"]["approach elevation"]]
            axes[2].bar(x + (k - 0.5) * 0.38, shares, 0.38, label=label, color=colors.get(label))
        axes[2].set_xticks(x, bins, fontsize=7)
        axes[2].set_xlabel("approach axis elevation (deg)")
        axes[2].set_ylabel("wider set reached (1 cm, cosine) %")
        axes[2].legend(fontsize=8)
    else:
        axes[2].set_axis_off()
    fig.tight_layout()
    fig.savefig(out / "reachability.png", dpi=110)
    plt.close(fig)
    return "reachability.png"
