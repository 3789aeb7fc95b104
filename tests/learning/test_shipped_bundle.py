"""The shipped bundle (models/default.safetensors) under the correspondence sweeps of app.learning.sweeps.

Two checks: floors any shipped bundle must keep (the part of the correspondence that holds today, so a retrained
bundle cannot silently lose it), and, for a bundle whose figures were measured and recorded here, exactly those
figures (so the report's and docs/learning.md's table is what the code measures). A retrained shipped bundle
is skipped by the second check (visibly) until its entry is added to RECORDED from:

    python -c "from app.learning.bundle import load_bundle; from app.learning.evaluate import bundle_sweeps; \
[print(r.to_markdown()) for r in bundle_sweeps(load_bundle('models/default.safetensors')).values()]"
"""

from __future__ import annotations

import pytest

from app.core.paths import models_dir
from app.learning.bundle import load_bundle
from app.learning.evaluate import bundle_sweeps

SEED, N_POSES = 0, 200

#: bundle id -> pipeline -> (set, motion) -> (dominant, monotonic, spin median, spin p95); spin None for wrist
#: flexion. Measured with seed 0, 200 base poses per angle and set.
RECORDED: dict[str, dict[str, dict[tuple[str, str], tuple[float, float, float | None, float | None]]]] = {
    "8e76c492a286": {
        "VAE pipeline": {
            ("inside", "abduction"): (1.0, 1.0, 1.82, 9.11),
            ("inside", "flexion"): (0.83, 1.0, 4.76, 23.29),
            ("inside", "rotation"): (0.995, 1.0, 1.93, 8.64),
            ("inside", "elbow"): (0.985, 1.0, 2.90, 11.04),
            ("inside", "pronation"): (0.995, 0.98, 2.24, 10.74),
            ("inside", "wrist flexion"): (0.795, 0.915, None, None),
            ("edge", "abduction"): (0.415, 0.815, 1.65, 13.24),
            ("edge", "flexion"): (0.185, 0.885, 3.80, 20.33),
            ("edge", "rotation"): (0.57, 0.97, 1.78, 15.83),
            ("edge", "elbow"): (0.335, 0.74, 1.94, 11.32),
            ("edge", "pronation"): (0.82, 0.765, 1.67, 15.42),
            ("edge", "wrist flexion"): (0.185, 0.55, None, None),
        },
        "baseline": {
            ("inside", "abduction"): (0.96, 1.0, 1.60, 9.44),
            ("inside", "flexion"): (0.905, 1.0, 4.58, 14.81),
            ("inside", "rotation"): (0.96, 0.955, 3.00, 10.78),
            ("inside", "elbow"): (0.97, 1.0, 1.58, 6.49),
            ("inside", "pronation"): (1.0, 0.99, 1.10, 7.97),
            ("inside", "wrist flexion"): (0.615, 1.0, None, None),
            ("edge", "abduction"): (0.595, 0.985, 0.80, 9.18),
            ("edge", "flexion"): (0.18, 1.0, 4.29, 24.30),
            ("edge", "rotation"): (0.63, 0.83, 2.18, 13.20),
            ("edge", "elbow"): (0.63, 1.0, 1.52, 11.07),
            ("edge", "pronation"): (0.955, 0.95, 1.36, 9.79),
            ("edge", "wrist flexion"): (0.185, 0.8, None, None),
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
        pytest.skip(f"the shipped bundle {bundle_id} has no recorded sweep figures yet (the floors above still "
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
