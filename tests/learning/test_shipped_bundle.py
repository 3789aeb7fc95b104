"""The shipped bundle (models/default.safetensors) under the correspondence sweeps of app.learning.sweeps.

Two checks: floors any shipped bundle must keep (the part of the correspondence that holds today, so a retrained
bundle cannot silently lose it), and, for a bundle whose figures were measured and recorded here, exactly those
figures (so the report's and docs/learning.md's table is what the code measures). A retrained shipped bundle
is skipped by the second check (visibly) until its entry is added to RECORDED from:

    python -c "from app.learning.bundle import load_bundle; from app.learning.evaluation.mapping import bundle_sweeps; \
[print(r.to_markdown()) for r in bundle_sweeps(load_bundle('models/default.safetensors')).values()]"
"""

from __future__ import annotations

import pytest

from app.core.paths import models_dir
from app.learning.bundle import load_bundle
from app.learning.evaluation.mapping import bundle_sweeps

SEED, N_POSES = 0, 200

#: bundle id -> pipeline -> (set, motion) -> (dominant, monotonic, spin median, spin p95); spin None for wrist
#: flexion. Measured with seed 0, 200 base poses per angle and set, through the pipelines as served (operator
#: angles clamped into the bundle's input ranges; 8e76c492a286 has none stored: the comfortable ranges +- 5 deg).
RECORDED: dict[str, dict[str, dict[tuple[str, str], tuple[float, float, float | None, float | None]]]] = {
    "2a2c403f8f75": {
        "VAE pipeline": {
            ("inside", "abduction"): (1, 1, 0.71, 4.44),
            ("inside", "flexion"): (1, 1, 0.90, 4.19),
            ("inside", "rotation"): (1, 1, 0.46, 2.53),
            ("inside", "elbow"): (0.98, 1, 0.00, 1.64),
            ("inside", "pronation"): (1, 1, 0.00, 0.00),
            ("inside", "wrist flexion"): (0.945, 1, None, None),
            ("edge", "abduction"): (0.945, 1, 0.00, 1.48),
            ("edge", "flexion"): (0.615, 1, 0.00, 2.23),
            ("edge", "rotation"): (0.81, 1, 0.00, 1.93),
            ("edge", "elbow"): (0.635, 1, 0.00, 1.83),
            ("edge", "pronation"): (0.665, 1, 0.00, 0.62),
            ("edge", "wrist flexion"): (0.195, 1, None, None),
        },
        "baseline": {
            ("inside", "abduction"): (1, 1, 2.24, 9.28),
            ("inside", "flexion"): (0.985, 1, 3.90, 12.24),
            ("inside", "rotation"): (0.99, 1, 3.38, 12.10),
            ("inside", "elbow"): (0.995, 1, 3.47, 12.55),
            ("inside", "pronation"): (1, 1, 1.66, 8.59),
            ("inside", "wrist flexion"): (0.885, 1, None, None),
            ("edge", "abduction"): (0.965, 1, 0.06, 4.31),
            ("edge", "flexion"): (0.45, 1, 0.36, 10.49),
            ("edge", "rotation"): (0.585, 1, 0.84, 11.18),
            ("edge", "elbow"): (0.68, 1, 0.54, 4.84),
            ("edge", "pronation"): (0.71, 1, 0.00, 3.36),
            ("edge", "wrist flexion"): (0.19, 1, None, None),
        },
    },
    "d5c809ccf87b": {
        "VAE pipeline": {
            ("inside", "abduction"): (1, 1, 1.70, 7.11),
            ("inside", "flexion"): (1, 1, 3.21, 8.82),
            ("inside", "rotation"): (1, 1, 1.55, 7.30),
            ("inside", "elbow"): (1, 1, 2.55, 8.19),
            ("inside", "pronation"): (0.995, 1, 1.66, 8.22),
            ("inside", "wrist flexion"): (0.915, 1, None, None),
            ("edge", "abduction"): (0.935, 1, 0.06, 4.38),
            ("edge", "flexion"): (0.59, 1, 0.28, 5.04),
            ("edge", "rotation"): (0.71, 1, 0.31, 4.54),
            ("edge", "elbow"): (0.665, 1, 0.05, 4.21),
            ("edge", "pronation"): (0.675, 1, 0.00, 3.08),
            ("edge", "wrist flexion"): (0.31, 1, None, None),
        },
        "baseline": {
            ("inside", "abduction"): (1, 1, 2.36, 8.63),
            ("inside", "flexion"): (0.97, 1, 4.61, 14.71),
            ("inside", "rotation"): (0.975, 1, 3.25, 15.43),
            ("inside", "elbow"): (0.985, 1, 4.15, 11.81),
            ("inside", "pronation"): (1, 1, 1.10, 11.60),
            ("inside", "wrist flexion"): (0.895, 1, None, None),
            ("edge", "abduction"): (0.96, 1, 0.01, 4.38),
            ("edge", "flexion"): (0.475, 1, 0.65, 10.62),
            ("edge", "rotation"): (0.64, 1, 0.67, 9.00),
            ("edge", "elbow"): (0.625, 1, 0.60, 5.33),
            ("edge", "pronation"): (0.665, 1, 0.00, 5.14),
            ("edge", "wrist flexion"): (0.19, 0.99, None, None),
        },
    },
    "8e76c492a286": {
        "VAE pipeline": {
            ("inside", "abduction"): (1, 1, 1.82, 9.11),
            ("inside", "flexion"): (0.83, 1, 4.76, 23.29),
            ("inside", "rotation"): (0.995, 1, 1.93, 8.64),
            ("inside", "elbow"): (0.985, 1, 2.90, 11.04),
            ("inside", "pronation"): (0.995, 0.98, 2.24, 10.74),
            ("inside", "wrist flexion"): (0.795, 0.915, None, None),
            ("edge", "abduction"): (0.81, 1, 0.10, 4.56),
            ("edge", "flexion"): (0.365, 1, 0.45, 12.44),
            ("edge", "rotation"): (0.64, 1, 0.17, 5.68),
            ("edge", "elbow"): (0.49, 1, 0.56, 5.93),
            ("edge", "pronation"): (0.8, 0.815, 1.35, 13.71),
            ("edge", "wrist flexion"): (0.28, 0.68, None, None),
        },
        "baseline": {
            ("inside", "abduction"): (0.96, 1, 1.60, 9.44),
            ("inside", "flexion"): (0.905, 1, 4.58, 14.81),
            ("inside", "rotation"): (0.96, 0.955, 3.00, 10.78),
            ("inside", "elbow"): (0.97, 1, 1.58, 6.49),
            ("inside", "pronation"): (1, 0.99, 1.10, 7.97),
            ("inside", "wrist flexion"): (0.615, 1, None, None),
            ("edge", "abduction"): (0.795, 1, 0.00, 3.30),
            ("edge", "flexion"): (0.31, 1, 0.54, 12.95),
            ("edge", "rotation"): (0.49, 0.81, 0.29, 6.50),
            ("edge", "elbow"): (0.595, 1, 0.28, 4.93),
            ("edge", "pronation"): (0.975, 0.965, 0.99, 8.88),
            ("edge", "wrist flexion"): (0.15, 0.99, None, None),
        },
    },
}


@pytest.fixture(scope="module")
def shipped():
    bundle = load_bundle(models_dir() / "default.safetensors")
    return bundle.id, bundle_sweeps(bundle, seed=SEED, n_poses=N_POSES)


def test_the_shipped_vae_pipeline_keeps_the_correspondence_that_holds_today(shipped):
    _, reports = shipped
    rep = reports["VAE pipeline"]
    for motion in ("abduction", "rotation", "elbow", "pronation"):
        assert rep.row("inside", motion).dominant >= 0.95, motion
    for r in rep.rows:
        if r.set == "inside":
            assert r.monotonic >= 0.9 and r.direction >= 0.95, r
            assert r.spin_median is None or r.spin_median <= 5.0, r
        assert r.sweeps == N_POSES


def test_the_recorded_sweep_figures_are_the_shipped_bundles(shipped):
    bundle_id, reports = shipped
    if bundle_id not in RECORDED:
        pytest.fail(f"the shipped bundle {bundle_id} has no recorded sweep figures (the floors above still "
                    "hold it): add them to RECORDED, see the module docstring")
    for label, rows in RECORDED[bundle_id].items():
        for (set_name, motion), (dominant, monotonic, spin_median, spin_p95) in rows.items():
            r = reports[label].row(set_name, motion)
            # One or two sweeps of 200 may flip across a threshold with another CPU's float rounding.
            assert r.dominant == pytest.approx(dominant, abs=0.011), (label, set_name, motion)
            assert r.monotonic == pytest.approx(monotonic, abs=0.011), (label, set_name, motion)
            if spin_median is None:
                assert r.spin_median is None
            else:
                assert r.spin_median == pytest.approx(spin_median, abs=0.05), (label, set_name, motion)
                assert r.spin_p95 == pytest.approx(spin_p95, abs=0.1), (label, set_name, motion)
