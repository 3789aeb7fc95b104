"""Method studies of the learned mapping: the figures of any set of pipelines, their spread over training seeds
or bundles, and how they grow with the amount of demonstration.

A *pipeline* is a callable (N, 12) operator degrees -> (N, 7) robot radians (app.learning.sweeps); a *trainer*
is a callable `train(pairs: PairArrays, seed: int) -> {label: pipeline}` that fits a method to demonstration
pairs (`current_method(vae)`: the shipped method's mapper and direct baseline over one VAE). A new method is
measured by passing its own trainer.

* `StudyData.build(seed)`: the fixed evaluation data: profile 1's pairs of the 86 actions (its held-out test
  actions are the held-out figures), profiles 2-4 (never trained on), and the novel configurations of
  `embody evaluate` section 6 (new random mimicable multi-joint actions, profile 1).
* `mapping_figures(pipelines, data)`: per pipeline, the `FIGURES` (held-out, novel, other people, and the
  correspondence sweeps summarised per set: the worst angle of each figure).
* `spread(runs)`: mean and range of each figure over runs (seeds or bundles); `seed_spread(train, seeds, data)`
  trains and measures one run per seed.
* `data_efficiency(train, data, minutes)`: the figures as a function of demonstration time. A demonstration of
  M minutes is a prefix of one seeded order of demonstration actions (the 86's training actions, shuffled,
  then further random mimicable multi-joint actions drawn for this study, mimicked by profile 1), cut where
  its pairs (40 Hz) reach M minutes; the 86's validation actions validate every run. Each run trains with the
  same optimiser step budget (`DEMO_STEPS`, the default method's schedule on its own pairs), so a longer
  demonstration is not also a longer training.
* `person_heldout(pipelines, profile)`: another person's held-out figures, the 86 actions' test split as that
  profile mimics it, leaving out the actions they demonstrated; what a calibration is judged on
  (app/experiment/calibration.py runs the console's calibration flow and measures it with this).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from app.learning.bundle import new_bundle
from app.learning.fast_inference import FastPipeline
from app.learning.mapper import MapperConfig, baseline_config
from app.learning.measures import pipeline_errors
from app.learning.operator_dataset import build_operator_dataset
from app.learning.sweeps import N_POSES, Pipeline, correspondence_sweeps
from app.learning.training.mapper import (
    METHODS,
    PairArrays,
    as_pairs,
    train_baseline,
    train_mapper,
    trained_ranges,
)
from app.operator.actions import ACTIONS, MULTI_SEED, get_action, random_actions
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics

Trainer = Callable[[Any, int], dict[str, Pipeline]]

PAIR_RATE_HZ: Final = 40.0
DEMO_MINUTES: Final = (2.0, 5.0, 10.0, 20.0, 40.0)
DEMO_POOL_SEED: Final = 4242  # random demonstration actions of the data-efficiency study (not 86, not section 6's)
DEMO_FIRST_ID: Final = 3000
#: Training pairs the default method ships with (profile 1, the 86 actions' training split and the 48 extra ones).
SHIPPED_TRAIN_PAIRS: Final = 22_637
#: Optimiser steps of every data-efficiency run: the default method's schedule (training.mapper.METHODS["default"]: its
#: epochs at its batch) over the pairs it ships with.
DEMO_STEPS: Final = METHODS["default"].training.epochs * -(-SHIPPED_TRAIN_PAIRS // METHODS["default"].training.batch)
NOVEL_ACTIONS: Final = 20

#: (key, label, unit, better): the figures of `mapping_figures`, in report order; better is "low" or "high".
FIGURES: Final[tuple[tuple[str, str, str, str], ...]] = (
    ("heldout_joint_mae", "profile 1 held-out joint MAE", "deg", "low"),
    ("heldout_tool_median", "profile 1 held-out tool median", "cm", "low"),
    ("heldout_tool_p95", "profile 1 held-out tool p95", "cm", "low"),
    ("heldout_cos", "profile 1 held-out cosine", "", "high"),
    ("novel_tool_median", "novel configurations tool median", "cm", "low"),
    ("novel_tool_p95", "novel configurations tool p95", "cm", "low"),
    ("novel_cos", "novel configurations cosine", "", "high"),
    ("novel_roll", "novel configurations J5+J7 error", "deg", "low"),
    ("others_tool_median", "profiles 2-4 tool median (mean of 3)", "cm", "low"),
    ("inside_dominant", "sweeps inside: dominant, worst angle", "%", "high"),
    ("inside_monotonic", "sweeps inside: monotonic, worst angle", "%", "high"),
    ("inside_spin_median", "sweeps inside: spin median, worst angle", "deg", "low"),
    ("inside_spin_p95", "sweeps inside: spin p95, worst angle", "deg", "low"),
    ("edge_monotonic", "sweeps edge: monotonic, worst angle", "%", "high"),
    ("edge_spin_p95", "sweeps edge: spin p95, worst angle", "deg", "low"),
    ("sweep_targets_met", "sweep targets met (of 33)", "", "high"),
)


@dataclass
class StudyData:
    """The evaluation data every run of a study is measured on (built once)."""

    p1: Any  # OperatorDataset, profile 1, the 86 actions
    others: dict[int, Any]  # profile -> OperatorDataset of the 86 actions
    novel: Any  # OperatorDataset of the novel actions, profile 1
    seed: int

    @classmethod
    def build(cls, seed: int = 0, profiles: Sequence[int] = (2, 3, 4), novel: int = NOVEL_ACTIONS,
              progress: bool = False, actions: Sequence[Any] | None = None) -> StudyData:

        acts = None if actions is None else tuple(actions)
        p1 = build_operator_dataset(profile=1, seed=seed, progress=progress, actions=acts)
        others = {p: build_operator_dataset(profile=p, seed=seed, progress=progress, actions=acts) for p in profiles}
        novel_seed = seed + 1000 if seed + 1000 != MULTI_SEED else seed + 1001  # as evaluate's section 6
        nv = build_operator_dataset(profile=1, seed=seed, progress=progress,
                                    actions=random_actions(novel, novel_seed))
        return cls(p1=p1, others=others, novel=nv, seed=seed)


# -- figures --------------------------------------------------------------------------------------------------
def _errors(kin: Any, ds: Any, mask: np.ndarray, pipeline: Pipeline) -> dict[str, Any]:
    return pipeline_errors(kin, ds.q[mask].astype(np.float64), np.asarray(pipeline(ds.angles[mask]), float))


def mapping_figures(pipelines: dict[str, Pipeline], data: StudyData, *, sweep_poses: int = N_POSES
                    ) -> dict[str, dict[str, float]]:
    """{label: {figure key: value}} for the `FIGURES` (fractions as percentages)."""

    kin = Kinematics(get_robot("gen3"))
    out: dict[str, dict[str, float]] = {}
    test = data.p1.split == 2
    for label, pipe in pipelines.items():
        f: dict[str, float] = {}
        h = _errors(kin, data.p1, test, pipe)
        f.update(heldout_joint_mae=h["joint_mae_mean_deg"], heldout_tool_median=h["tool_cm_median"],
                 heldout_tool_p95=h["tool_cm_p95"], heldout_cos=h["cos_mean"])
        n = _errors(kin, data.novel, np.ones(len(data.novel.q), bool), pipe)
        f.update(novel_tool_median=n["tool_cm_median"], novel_tool_p95=n["tool_cm_p95"], novel_cos=n["cos_mean"],
                 novel_roll=n["roll_mae_deg"])
        if data.others:
            f["others_tool_median"] = float(np.mean([
                _errors(kin, ds, np.ones(len(ds.q), bool), pipe)["tool_cm_median"] for ds in data.others.values()]))
        if sweep_poses > 0:
            rep = correspondence_sweeps(pipe, seed=data.seed, n_poses=sweep_poses, label=label)
            inside = [r for r in rep.rows if r.set == "inside"]
            edge = [r for r in rep.rows if r.set == "edge"]
            f.update(
                inside_dominant=100 * min(r.dominant for r in inside),
                inside_monotonic=100 * min(r.monotonic for r in inside),
                inside_spin_median=max(r.spin_median for r in inside if r.spin_median is not None),
                inside_spin_p95=max(r.spin_p95 for r in inside if r.spin_p95 is not None),
                edge_monotonic=100 * min(r.monotonic for r in edge),
                edge_spin_p95=max(r.spin_p95 for r in edge if r.spin_p95 is not None),
                sweep_targets_met=float(sum(c.passed for c in rep.checks())))
        out[label] = f
    return out


def spread(runs: Sequence[dict[str, dict[str, float]]]) -> dict[str, dict[str, tuple[float, float, float]]]:
    """{label: {figure: (mean, min, max)}} over runs of `mapping_figures` (labels and figures all runs share)."""
    if not runs:
        raise ValueError("spread needs at least one run")
    labels = [lab for lab in runs[0] if all(lab in r for r in runs)]
    out: dict[str, dict[str, tuple[float, float, float]]] = {}
    for lab in labels:
        keys = [k for k in runs[0][lab] if all(k in r[lab] for r in runs)]
        out[lab] = {k: (float(np.mean(v)), float(np.min(v)), float(np.max(v)))
                    for k in keys for v in [np.array([r[lab][k] for r in runs], dtype=float)]}
    return out


def seed_spread(train: Trainer, seeds: Sequence[int], data: StudyData, *, sweep_poses: int = N_POSES,
                progress: Callable[[str], None] | None = None) -> list[dict[str, dict[str, float]]]:
    """One `mapping_figures` run per seed of `train` on profile 1's pairs of the 86 actions."""

    pairs = as_pairs(data.p1)
    runs = []
    for s in seeds:
        if progress:
            progress(f"training seed {s}")
        runs.append(mapping_figures(train(pairs, s), data, sweep_poses=sweep_poses))
    return runs


# -- trainers -------------------------------------------------------------------------------------------------
def current_method(vae: Any, *, steps: int | None = None, baseline: bool = True, method: str = "default") -> Trainer:
    """A named method of `app.learning.training.mapper.METHODS` (default: the shipped one): its mapper and direct baseline
    (dropout, loss, schedule, or `steps` optimiser steps) over the fixed `vae`, with the pairs' input ranges;
    pipelines "VAE pipeline" and "baseline" (FastPipeline; `baseline=False`: the VAE pipeline alone)."""
    m = METHODS[method]

    def train(pairs: Any, seed: int) -> dict[str, Pipeline]:
        mapper, _ = train_mapper(pairs, vae, MapperConfig(outputs=vae.config.latent, dropout=m.dropout), seed=seed,
                                 steps=steps, training=m.training, loss=m.loss, progress=False)
        ranges = trained_ranges(pairs, seed)
        if not baseline:
            return {"VAE pipeline": FastPipeline(new_bundle(vae, mapper, input_ranges=ranges)).batch}
        base, _ = train_baseline(pairs, replace(baseline_config(), dropout=m.dropout), seed=seed, steps=steps,
                                 training=m.training, progress=False)
        bundle = new_bundle(vae, mapper, base, input_ranges=ranges)
        return {"VAE pipeline": FastPipeline(bundle).batch, "baseline": FastPipeline(bundle, use_baseline=True).batch}

    return train


def bundle_pipelines(bundle: Any) -> dict[str, Pipeline]:
    """A bundle's "VAE pipeline" and "baseline" (those it has)."""
    out: dict[str, Pipeline] = {}
    if bundle.mapper is not None:
        out["VAE pipeline"] = FastPipeline(bundle).batch
    if bundle.baseline is not None:
        out["baseline"] = FastPipeline(bundle, use_baseline=True).batch
    return out


def person_heldout(pipelines: dict[str, Pipeline], profile: int, *, seed: int = 0, exclude: Sequence[str] = (),
                   data: Any = None) -> dict[str, dict[str, Any]]:
    """{label: pipeline_errors} of each pipeline on `profile`'s mimicry (seed `seed`) of the 86 actions' test
    split, without the actions named in `exclude` (a calibration's own takes). `data`: that dataset, if built."""
    ds = data if data is not None else build_operator_dataset(profile=profile, seed=seed, progress=False,
                                                              actions=ACTIONS)
    left_out = [get_action(name).id for name in exclude]
    mask = (ds.split == 2) & ~np.isin(ds.action_id, left_out)
    if not mask.any():
        raise ValueError(f"profile {profile}: no held-out test pairs left")
    kin = Kinematics(get_robot("gen3"))
    return {label: _errors(kin, ds, mask, pipe) for label, pipe in pipelines.items()}


# -- data efficiency --------------------------------------------------------------------------------------------
def demonstration_pool(data: StudyData, minutes: float, *, progress: bool = False) -> Any:
    """PairArrays of the data-efficiency pool with at least `minutes` of training pairs, plus per-pair action
    order (`order`, the position of the pair's action in the demonstration order) for cutting prefixes."""

    p1 = data.p1
    train_ids = np.unique(p1.action_id[p1.split == 0])
    rng = np.random.default_rng([data.seed, DEMO_POOL_SEED])
    order_ids = list(rng.permutation(train_ids))
    angles, windows, split, ids = [p1.angles], [p1.windows], [p1.split.copy()], [p1.action_id.astype(np.int64)]
    have = float(np.sum(p1.split == 0)) / PAIR_RATE_HZ / 60.0
    if have < minutes:
        per_action_min = have / len(train_ids)
        count = int(np.ceil((minutes - have) / per_action_min * 1.3)) + 1
        extra = build_operator_dataset(profile=1, seed=data.seed, progress=progress,
                                       actions=random_actions(count, DEMO_POOL_SEED, first_id=DEMO_FIRST_ID,
                                                              prefix="demo"))
        angles.append(extra.angles)
        windows.append(extra.windows)
        split.append(np.zeros(len(extra.angles), np.uint8))
        ids.append(extra.action_id.astype(np.int64))
        order_ids += list(np.unique(extra.action_id))
    action_id = np.concatenate(ids)
    pos = {int(a): i for i, a in enumerate(order_ids)}
    order = np.array([pos.get(int(a), -1) for a in action_id])
    sp = np.concatenate(split)
    keep = sp != 2  # the 86's test actions stay out of every demonstration
    pool = PairArrays(np.concatenate(angles)[keep], np.concatenate(windows)[keep], None, sp[keep])
    return pool, order[keep]


def demonstration(pool: Any, order: np.ndarray, minutes: float) -> tuple[Any, int]:
    """The prefix of the demonstration order with `minutes` of training pairs: (PairArrays, actions used)."""

    train = pool.split == 0
    need = int(round(minutes * 60.0 * PAIR_RATE_HZ))
    per_action = np.bincount(order[train], minlength=int(order.max()) + 1)
    cum = np.cumsum(per_action)
    if cum[-1] < need:
        raise ValueError(f"the pool holds {cum[-1] / PAIR_RATE_HZ / 60:.1f} min of pairs, fewer than {minutes}")
    n_actions = int(np.searchsorted(cum, need) + 1)
    mask = (pool.split == 1) | (train & (order < n_actions))
    return PairArrays(pool.angles[mask], pool.windows[mask], None, pool.split[mask]), n_actions


def data_efficiency(train: Trainer, data: StudyData, minutes: Sequence[float] = DEMO_MINUTES, *, seed: int = 0,
                    sweep_poses: int = N_POSES, progress: Callable[[str], None] | None = None
                    ) -> list[dict[str, Any]]:
    """[{"minutes", "pairs", "actions", "figures": mapping_figures(...)}] for each demonstration length."""
    pool, order = demonstration_pool(data, max(minutes))
    rows = []
    for m in minutes:
        pairs, n_actions = demonstration(pool, order, m)
        if progress:
            progress(f"{m:g} min: {int(np.sum(pairs.split == 0))} pairs from {n_actions} actions")
        figs = mapping_figures(train(pairs, seed), data, sweep_poses=sweep_poses)
        rows.append({"minutes": float(m), "pairs": int(np.sum(pairs.split == 0)), "actions": n_actions,
                     "figures": figs})
    return rows


# -- reports ----------------------------------------------------------------------------------------------------
def _fmt(value: float, unit: str) -> str:
    return f"{value:.3f}" if unit == "" and value <= 1.0 else (f"{value:.0f}" if unit == "%" else f"{value:.2f}")


def spread_table(agg: dict[str, dict[str, tuple[float, float, float]]], runs: int) -> str:
    """Markdown: one row per figure, one column per pipeline, `mean [min, max]` over `runs`."""
    labels = list(agg)
    lines = [f"| figure ({runs} runs: mean [min, max]) | " + " | ".join(labels) + " |",
             "|---|" + "---|" * len(labels)]
    for key, name, unit, _ in FIGURES:
        if not all(key in agg[lab] for lab in labels):
            continue
        cells = []
        for lab in labels:
            mean, lo, hi = agg[lab][key]
            cells.append(f"{_fmt(mean, unit)} [{_fmt(lo, unit)}, {_fmt(hi, unit)}]")
        lines.append(f"| {name}{f' ({unit})' if unit else ''} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


EFFICIENCY_COLUMNS: Final = ("heldout_tool_median", "heldout_joint_mae", "novel_tool_median", "novel_tool_p95",
                             "inside_dominant", "sweep_targets_met")


def efficiency_table(rows: Sequence[dict[str, Any]]) -> str:
    names = {k: (n, u) for k, n, u, _ in FIGURES}
    labels = list(rows[0]["figures"]) if rows else []
    head = [f"{lab}: {names[k][0]}{f' ({names[k][1]})' if names[k][1] else ''}"
            for lab in labels for k in EFFICIENCY_COLUMNS]
    lines = ["| minutes | training pairs | actions | " + " | ".join(head) + " |",
             "|---|---|---|" + "---|" * len(head)]
    for r in rows:
        cells = [_fmt(r["figures"][lab][k], names[k][1]) if k in r["figures"][lab] else "-"
                 for lab in labels for k in EFFICIENCY_COLUMNS]
        lines.append(f"| {r['minutes']:g} | {r['pairs']} | {r['actions']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def efficiency_figure(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """PNG: held-out and novel tool medians (cm) against demonstration minutes, per pipeline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    minutes = [r["minutes"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for lab in rows[0]["figures"]:
        a1.plot(minutes, [r["figures"][lab]["heldout_tool_median"] for r in rows], "o-", label=f"{lab}, held-out")
        a1.plot(minutes, [r["figures"][lab]["novel_tool_median"] for r in rows], "s--", label=f"{lab}, novel")
        if "inside_dominant" in rows[0]["figures"][lab]:
            a2.plot(minutes, [r["figures"][lab]["sweep_targets_met"] for r in rows], "o-", label=lab)
    a1.axhline(1.5, color="tab:green", ls=":", lw=1, label="held-out target 1.5 cm")
    a1.axhline(2.0, color="tab:red", ls=":", lw=1, label="novel target 2 cm")
    a1.set_ylabel("median tool error (cm)")
    a2.set_ylabel("sweep targets met (of 33)")
    for ax in (a1, a2):
        ax.set_xscale("log")
        ax.minorticks_off()  # the log axis' own minor labels would overlap the minutes
        ax.set_xticks(minutes, [f"{m:g}" for m in minutes])
        ax.set_xlabel("demonstration (minutes of profile-1 pairs)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
