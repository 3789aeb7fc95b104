"""Sections 8-9 of the evaluation, on request: the mapping's figures over training seeds or given bundles, and
against demonstration time (the studies themselves are app.learning.studies)."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from app.learning.bundle import load_bundle
from app.learning.studies import (
    StudyData,
    bundle_pipelines,
    current_method,
    data_efficiency,
    efficiency_figure,
    mapping_figures,
    seed_spread,
    spread,
)


def study_data(built: dict[int, Any], novel_ds: Any, seed: int, actions: Sequence[Any] | None, novel: int,
               progress: bool) -> StudyData:
    """The evaluation data of the studies: the datasets sections 5-6 played, or built here when they lack some."""
    if 1 in built and novel_ds is not None:
        return StudyData(p1=built[1], others={p: d for p, d in built.items() if p != 1}, novel=novel_ds, seed=seed)
    return StudyData.build(seed=seed, actions=actions, novel=max(novel, 1), progress=progress)


def seed_section(bundle: Any, data: StudyData, seeds: int, seed_steps: int | None, sweep_poses: int,
                 progress: bool) -> dict[str, Any]:
    """Section 8 over `seeds` training seeds of the mapper and baseline, over the bundle's VAE."""
    say = (lambda text: print(text, file=sys.stderr)) if progress else None
    runs = seed_spread(current_method(bundle.vae, steps=seed_steps), range(seeds), data, sweep_poses=sweep_poses,
                       progress=say)
    return {
        "what": f"{seeds} training seeds of the mapper and baseline", "runs": seeds,
        "note": f"The mapper and the baseline retrained with seeds 0..{seeds - 1} (the current method, "
                f"{'its default schedule' if seed_steps is None else f'{seed_steps} optimiser steps'}) on "
                "profile 1's pairs over this bundle's VAE: the VAE (10 min to train) "
                "is the same in every run, so sections 1-3 have no spread here.",
        "aggregate": spread(runs), "runs_figures": runs}


def bundles_section(bundles: Sequence[Path | str], data: StudyData, sweep_poses: int) -> dict[str, Any]:
    """Section 8 over given bundles, measured on the same data."""
    runs = [mapping_figures(bundle_pipelines(load_bundle(b)), data, sweep_poses=sweep_poses) for b in bundles]
    return {
        "what": f"{len(bundles)} bundles", "runs": len(bundles),
        "note": "Bundles " + ", ".join(f"`{b}`" for b in bundles) + " measured on the same data.",
        "aggregate": spread(runs), "runs_figures": runs}


def efficiency_section(bundle: Any, data: StudyData, demo_minutes: Sequence[float], demo_steps: int, seed: int,
                       sweep_poses: int, progress: bool, out: Path) -> dict[str, Any]:
    """Section 9: the figures at each demonstration length; writes data_efficiency.png into `out`."""
    say = (lambda text: print(text, file=sys.stderr)) if progress else None
    rows = data_efficiency(current_method(bundle.vae, steps=demo_steps), data, demo_minutes, seed=seed,
                           sweep_poses=sweep_poses, progress=say)
    efficiency_figure(rows, out / "data_efficiency.png")
    return {
        "seed": seed, "rows": rows,
        "note": f"The current method's mapper and baseline trained over this bundle's VAE on the first M "
                f"minutes of one seeded demonstration order (profile 1's training actions of the 86, then "
                f"further random mimicable multi-joint actions; app/learning/studies.py), each for "
                f"{demo_steps} optimiser steps; held-out: profile 1's test actions, novel: section 6's."}
