"""`evaluate`: every section of the report in order, then report.md, metrics.json and the figures."""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from app.learning.bundle import load_bundle
from app.learning.dataset_io import same_dataset
from app.learning.evaluation.figures import figures as write_figures
from app.learning.evaluation.latent import (
    COMPARE_STEPS,
    comparison_vaes,
    latent_studies,
    reconstruction,
    test_windows,
)
from app.learning.evaluation.mapping import NOVEL_ACTIONS, novel_section, operator_sections, sweeps_section
from app.learning.evaluation.reach import reach_section
from app.learning.evaluation.report import report, strip
from app.learning.evaluation.spread import bundles_section, efficiency_section, seed_section, study_data
from app.learning.evaluation.targets import as_records, evaluation_targets
from app.learning.reachability import STARTS, STEPS
from app.learning.robot_dataset import load_robot_dataset
from app.learning.studies import DEMO_STEPS
from app.learning.sweeps import N_POSES
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics

#: Held-out configurations (and wider-set configurations) of the reachability section.
REACH_TARGETS = 500


def evaluate(bundle_path: Path | str, out_dir: Path | str, *, trials: int = 10000, seed: int = 0,
             robot_dataset: Any = None, compare_vae: Any = None, compare_steps: int = COMPARE_STEPS,
             profiles: Sequence[int] = (1, 2, 3, 4), actions: Sequence[Any] | None = None,
             novel: int = NOVEL_ACTIONS, sweep_poses: int = N_POSES, seeds: int = 0, seed_steps: int | None = None,
             bundles: Sequence[Path | str] = (), demo_minutes: Sequence[float] = (), demo_steps: int = DEMO_STEPS,
             reach_targets: int = REACH_TARGETS, reach_wide: int = REACH_TARGETS, reach_starts: int = STARTS,
             reach_steps: int = STEPS, progress: bool = True,
             command: str = "embody evaluate") -> dict[str, Any]:
    """Measure every section (app.learning.evaluation), write report.md, metrics.json and the PNGs to `out_dir`.

    `robot_dataset`: a RobotDataset or a path (default data/robot_trajectories.safetensors). `compare_vae`:
    `{label: (vae, annealed)}` of further VAEs for sections 2-3 (default: one with and one without annealing,
    trained for `compare_steps` steps each and cached). `actions`: the
    operator actions to play (default all 86; tests pass a few). `sweep_poses`: base poses per angle and set of
    the correspondence sweeps (0: no sweeps). `seeds`: retrain the mapper and baseline over the bundle's VAE with
    seeds 0..seeds-1 (`seed_steps` optimiser steps each; None: the method's default schedule) and report the
    spread (section 9); `bundles`: the spread over these bundles (section 9);
    `demo_minutes`: the data-efficiency study at these demonstration lengths, each run trained for `demo_steps`
    optimiser steps (section 10). `reach_targets` held-out configurations and `reach_wide` of the wider set for
    the reachability (section 8; 0: none), searched `reach_steps` steps from `reach_starts` starts (over
    `bundles` too). Returns the metrics (also in metrics.json).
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
    m = _header(bundle, bundle_path, seed, command, robot_dataset)

    # 1.-3. the VAE
    test = test_windows(robot_dataset)
    m["vae"] = reconstruction(bundle, robot_dataset)
    compare, m["comparison"] = comparison_vaes(robot_dataset, compare_vae, compare_steps, seed, progress)
    studies = latent_studies(bundle, compare, test, trials, seed)
    m["studies"] = studies
    m["interpolation"] = {"trials": trials}

    # 4.-7. the mapping
    sections, built = operator_sections(bundle, kin, profiles, actions, seed, progress)
    m.update(sections)
    novel_paths: dict[str, Any] = {}
    novel_ds = None
    if novel > 0 and 1 in profiles and (bundle.mapper is not None or bundle.baseline is not None):
        m["novel"], novel_paths, novel_ds = novel_section(bundle, kin, built[1], novel, seed, progress)
    if sweep_poses > 0:
        sweeps = sweeps_section(bundle, seed, sweep_poses)
        if sweeps is not None:
            m["sweeps"] = sweeps

    # 8. reachability
    if reach_targets > 0 and (bundle.mapper is not None or bundle.baseline is not None):
        m["reachability"] = reach_section(bundle, robot_dataset, reach_targets, reach_wide, seed, bundles,
                                          reach_starts, reach_steps)

    # 9.-10. studies over seeds, bundles and demonstration time
    if seeds > 0 or bundles or demo_minutes:
        data = study_data(built, novel_ds, seed, actions, novel, progress)
        m["spread"] = []
        if seeds > 0:
            m["spread"].append(seed_section(bundle, data, seeds, seed_steps, sweep_poses, progress))
        if bundles:
            m["spread"].append(bundles_section(bundles, data, sweep_poses))
        if demo_minutes:
            m["data_efficiency"] = efficiency_section(bundle, data, demo_minutes, demo_steps, seed, sweep_poses,
                                                      progress, out)

    targets = evaluation_targets(m)
    m["targets"] = as_records(targets)
    m["seconds"] = time.perf_counter() - start
    figures = write_figures(out, m, studies, novel_paths) + (["data_efficiency.png"] if m.get("data_efficiency")
                                                             else [])
    (out / "report.md").write_text(report(m, targets, figures))
    (out / "metrics.json").write_text(json.dumps(strip(m), indent=1))
    m["figures"] = figures
    return m


def _header(bundle: Any, bundle_path: Path | str, seed: int, command: str, robot_dataset: Any) -> dict[str, Any]:
    """What the report's first line and section 1 say about the run: the bundle, the machine, the dataset."""
    bundle_hash = str((bundle.metadata.get("dataset_hashes") or {}).get("robot", ""))
    recorded = bundle.metadata.get("dataset_fingerprints") or {}
    return {"bundle": {"id": bundle.id, "path": str(bundle_path)}, "seed": seed, "command": command,
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                       f"{torch.get_num_threads()} torch threads",
            "robot_dataset": {"hash": robot_dataset.content_hash, "bundle_hash": bundle_hash,
                              "matches": bundle_hash == "" or same_dataset(robot_dataset.arrays(), bundle_hash,
                                                                           recorded.get("robot"))}}
