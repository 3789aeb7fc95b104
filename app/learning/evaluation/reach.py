"""Section 8 of the evaluation: reachability (app.learning.reachability) of the bundle's VAE pipeline and
direct baseline, on held-out configurations of the robot dataset and on a wider set of the Gen3's own, with the
regions where it fails; over given bundles too (`--bundles`), for the spread over training seeds."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app.learning.bundle import load_bundle
from app.learning.reachability import (
    ANGLE_DEG,
    COSINE,
    POSITION_CM,
    STARTS,
    STEPS,
    breakdown,
    bundle_reachability,
    held_out_configurations,
    wide_configurations,
)

#: The reachability target (issue 30): the share of held-out configurations reached (1 cm, cosine 0.97).
TARGET_SHARE = 0.95
PIPELINES = (("VAE pipeline", False), ("baseline", True))


def _labelled(bundle: Any) -> list[tuple[str, bool]]:
    return [(label, base) for label, base in PIPELINES
            if (bundle.baseline if base else bundle.mapper) is not None]


def reach_section(bundle: Any, robot_dataset: Any, n_test: int, n_wide: int, seed: int,
                  bundles: Sequence[Path | str] = (), starts: int = STARTS, steps: int = STEPS) -> dict[str, Any]:
    """The section's metrics: per pipeline its summary, breakdown and per-target errors on the held-out set,
    its summary on the wider set, and the summaries of each of `bundles` on the held-out set."""
    q_test = held_out_configurations(robot_dataset, n_test, seed)
    out: dict[str, Any] = {"seed": seed, "targets": int(len(q_test)), "starts": starts, "steps": steps,
                           "position_cm": POSITION_CM, "cosine": COSINE, "angle_deg": ANGLE_DEG,
                           "pipelines": {}, "wide": {}, "bundles": []}
    for label, base in _labelled(bundle):
        r = bundle_reachability(bundle, q_test, use_baseline=base, seed=seed, starts=starts, steps=steps)
        out["pipelines"][label] = {**r.summary(), "breakdown": breakdown(r),
                                   "axis_cm": r.axis_cm, "axis_deg": np.degrees(np.arccos(np.clip(r.axis_cos, -1, 1))),
                                   "pose_deg": r.pose_deg}
    if n_wide > 0:
        q_wide = wide_configurations(n_wide, seed)
        out["wide_targets"] = int(len(q_wide))
        for label, base in _labelled(bundle):
            r = bundle_reachability(bundle, q_wide, use_baseline=base, seed=seed, starts=starts, steps=steps)
            out["wide"][label] = {**r.summary(), "breakdown": breakdown(r)}
    for path in bundles:
        other = load_bundle(path)
        row = {"bundle": other.id, "path": str(path)}
        for label, base in _labelled(other):
            row[label] = bundle_reachability(other, q_test, use_baseline=base, seed=seed, starts=starts,
                                             steps=steps).summary()
        out["bundles"].append(row)
    return out

