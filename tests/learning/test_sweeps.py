"""Correspondence sweeps: the definitions on hand-computed pipelines, and the base poses each set promises."""

from __future__ import annotations

import numpy as np
import pytest

from app.learning.sweeps import (
    _COMFORT,
    _NATURAL,
    BENT_WRIST_DEG,
    MONOTONIC_TOL_DEG,
    SPAN_DEG,
    STEPS,
    SWEPT,
    _motion_values,
    base_poses,
    correspondence_sweeps,
    nominal_pipeline,
    sweep_measures,
    sweep_table,
)
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG, index
from app.operator.model import human_to_robot, wrap_robot_deg
from app.robots import gen3

N = 40


def linear_pipeline(angles_deg: np.ndarray) -> np.ndarray:
    """A toy whose sweep figures are known by hand (joints in degrees, returned in radians).

    abduction -> J1 (gain 1); flexion -> J2 (gain -1) and J5 +0.5 / J7 -0.3 (spin 0.3 deg per 1 deg step);
    rotation -> J3 (gain 1) plus a 3 deg sine of 10 deg period (so J3 steps backwards: not monotonic);
    elbow -> J4 the wrong way (gain +1, the correspondence's is -1); pronation -> J5 and J7 together (+0.6 / +0.4:
    no spin); wrist flexion -> J5 (gain 2), so J6 never dominates.
    """
    a = np.asarray(angles_deg, dtype=float)
    q = np.zeros((len(a), 7))
    sx, sz, sy = a[:, index("jRightShoulder_x")], a[:, index("jRightShoulder_z")], a[:, index("jRightShoulder_y")]
    ez, ey, wz = a[:, index("jRightElbow_z")], a[:, index("jRightElbow_y")], a[:, index("jRightWrist_z")]
    q[:, 0] = sx
    q[:, 1] = -sz
    q[:, 2] = sy + 3.0 * np.sin(2 * np.pi * sy / 10.0)
    q[:, 3] = ez
    q[:, 4] = 0.5 * sz + 0.6 * ey + 2.0 * wz
    q[:, 6] = -0.3 * sz + 0.4 * ey
    q[:, 5] = 0.1 * wz
    return np.deg2rad(q)


@pytest.fixture(scope="module")
def toy():
    return correspondence_sweeps(linear_pipeline, seed=3, n_poses=N, label="toy")


def test_a_linear_pipeline_gives_the_figures_computed_by_hand(toy):
    steps = STEPS - 1
    step = 2 * SPAN_DEG / steps
    for set_name in ("inside", "edge"):
        ab, fl = toy.row(set_name, "abduction"), toy.row(set_name, "flexion")
        assert ab.dominant == 1.0 and ab.monotonic == 1.0 and ab.spin_median == pytest.approx(0.0, abs=1e-9)
        # J2 moves 30 deg, J5 15, J7 9: J2 dominates; J5 and J7 cancel by min(0.5, 0.3) per degree: 9 deg.
        assert fl.dominant == 1.0 and fl.monotonic == 1.0 and fl.direction == 1.0
        assert fl.spin_median == pytest.approx(0.3 * step * steps, abs=1e-6)
        assert fl.spin_p95 == pytest.approx(9.0, abs=1e-6)
        assert toy.row(set_name, "rotation").monotonic == 0.0
        elbow = toy.row(set_name, "elbow")
        assert elbow.dominant == 1.0 and elbow.monotonic == 1.0 and elbow.direction == 0.0
        pron = toy.row(set_name, "pronation")
        assert pron.dominant == 1.0 and pron.spin_p95 == pytest.approx(0.0, abs=1e-9)
        wrist = toy.row(set_name, "wrist flexion")
        assert wrist.dominant == 0.0 and wrist.dominant_joints[4] == 1.0
        assert wrist.spin_median is None and wrist.monotonic == 1.0
    assert not toy.passed
    missed = {(c.set, c.motion, c.figure) for c in toy.checks() if not c.passed}
    assert ("inside", "flexion", "spin_p95") in missed and ("inside", "rotation", "monotonic") in missed
    assert ("inside", "wrist flexion", "dominant") in missed and ("inside", "abduction", "dominant") not in missed


def test_the_nominal_correspondence_follows_itself_inside_the_ranges():
    rep = correspondence_sweeps(nominal_pipeline, seed=0, n_poses=N)
    for r in rep.rows:
        if r.set == "inside" or r.motion != "wrist flexion":
            assert r.monotonic == 1.0 and r.direction == 1.0, r
        if r.motion != "wrist flexion":
            assert r.dominant == 1.0 and r.spin_p95 == pytest.approx(0.0, abs=1e-9), r
    assert rep.row("inside", "wrist flexion").dominant >= 0.95


def test_measures_follow_their_definitions_at_the_tolerance():
    n, steps = 3, 5
    q = np.zeros((n, steps, 7))
    q[0, :, 3] = [0.0, 1.0, 2.0, 2.0 - 0.9 * MONOTONIC_TOL_DEG, 3.0]  # back by less than the tolerance
    q[1, :, 3] = [0.0, 1.0, 2.0, 2.0 - 1.1 * MONOTONIC_TOL_DEG, 3.0]  # back by more
    q[2, :, 3] = 0.0  # does not move: monotonic (saturated)
    q[1, :, 4] = [0.0, 2.0, 4.0, 6.0, 8.0]  # J5 moves most in sweep 1: 8 deg path, J4 3.55
    q[1, :, 6] = [0.0, -1.0, -2.0, -3.0, -4.0]
    m = sweep_measures(np.deg2rad(q), joint=3)
    assert m["monotonic"].tolist() == [True, False, True]
    assert m["dominant"].tolist() == [True, False, False]
    assert m["spin"] == pytest.approx([0.0, 4.0, 0.0])
    # Wrapped steps: +179 -> -179 is a 2 deg step, not 358.
    w = np.zeros((1, 3, 7))
    w[0, :, 4] = np.deg2rad([178.0, 179.5, -179.0])
    assert sweep_measures(w, joint=4)["path"][0, 4] == pytest.approx(3.0)


@pytest.mark.parametrize("sw", SWEPT, ids=lambda s: s.motion)
def test_inside_sweeps_stay_in_the_comfortable_ranges(sw):
    frames, q_base = base_poses(sw, "inside", N, np.random.default_rng(5))
    assert frames.shape == (N, STEPS, 12)
    k = index(sw.angle)
    assert np.allclose(frames[:, -1, k] - frames[:, 0, k], 2 * SPAN_DEG)
    others = np.delete(frames, k, axis=2)
    assert np.allclose(others, others[:, :1])  # only the swept angle changes
    q = wrap_robot_deg(np.rad2deg(human_to_robot(frames, reference_q=np.deg2rad(q_base)[:, None, :])))
    lo = np.array([r[0] for r in gen3.TRAINING_RANGES_DEG])
    hi = np.array([r[1] for r in gen3.TRAINING_RANGES_DEG])
    assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
    rest = _motion_values(np.array(gen3.START_DEG, dtype=float))
    assert np.all((np.abs(_motion_values(q_base) - rest) >= 10.0).sum(axis=1) >= 3)
    if sw.motion == "wrist flexion":
        assert np.all(np.abs(q[..., 5]) >= BENT_WRIST_DEG)


@pytest.mark.parametrize("sw", SWEPT, ids=lambda s: s.motion)
def test_edge_sweeps_start_at_or_beyond_an_edge_of_the_swept_motion(sw):
    frames, q_base = base_poses(sw, "edge", N, np.random.default_rng(6))
    assert np.all((frames >= PLAUSIBLE_LOW_DEG) & (frames <= PLAUSIBLE_HIGH_DEG))
    value = _motion_values(q_base)[:, [s.motion for s in SWEPT].index(sw.motion)]
    lo, hi = _COMFORT[sw.motion]
    nat_lo, nat_hi = _NATURAL[sw.motion]
    at_edge = (value <= lo + 5.0 + 1e-9) | (value >= hi - 5.0 - 1e-9)
    straight = np.zeros(N, bool)
    if sw.motion == "wrist flexion":  # half of them from a straight wrist
        straight = np.abs(q_base[:, 5]) <= 3.0
        assert 0.25 < straight.mean() < 0.75
    assert np.all(at_edge | straight) and np.all((value >= nat_lo - 1e-9) & (value <= nat_hi + 1e-9))
    beyond = (value < lo) | (value > hi)
    assert beyond[~straight].mean() > 0.6


def test_one_seed_gives_the_same_sweeps_and_the_report_renders(toy):
    again = correspondence_sweeps(linear_pipeline, seed=3, n_poses=N, label="toy")
    assert again.rows == toy.rows
    other = correspondence_sweeps(linear_pipeline, seed=4, n_poses=N)
    assert other.row("inside", "rotation").sweeps == N
    md = toy.to_markdown()
    assert md.count("| toy |") == 12 and "**0 %** MISS" in md and "9.00" in md
    both = sweep_table({"a": toy, "b": other})
    assert both.count("| a |") == 12 and both.count("| b |") == 12
    d = toy.to_dict()
    assert d["passed"] is False and len(d["rows"]) == 12 and d["misses"]


def test_a_pipeline_of_the_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="expected"):
        correspondence_sweeps(lambda a: np.zeros((len(a), 6)), n_poses=2)
    with pytest.raises(ValueError, match="unknown sweep sets"):
        correspondence_sweeps(nominal_pipeline, n_poses=2, sets=("outside",))
