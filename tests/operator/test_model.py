"""The operator model (robot <-> arm angles) and the operator profiles."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.operator import model
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG, out_of_range
from app.operator.model import NOMINAL, Correspondence, human_to_robot, robot_to_human
from app.operator.profiles import ARM_RANGE_DEG, PROFILES, get_profile
from app.robots import gen3

LO = np.array([r[0] for r in gen3.TRAINING_RANGES_DEG])
HI = np.array([r[1] for r in gen3.TRAINING_RANGES_DEG])
NO_GIRDLE = Correspondence(girdle_abduction=0.0, girdle_flexion=0.0, carrying_deg=0.0, carrying_per_flexion=0.0,
                           wrist_pronation=0.0)


def random_q(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.deg2rad(rng.uniform(LO, HI, (n, 7)))


def test_start_configuration_is_the_arm_stretched_forward():
    h = robot_to_human(np.deg2rad(gen3.START_DEG), NO_GIRDLE)
    expected = np.zeros(12)
    expected[model.SH_Z] = 90.0  # shoulder flexed 90 deg: the arm forward; elbow straight, forearm neutral
    expected[model.WR_X] = 10.5  # the relaxed hand's slight ulnar deviation (the robot's J6 = -30 deg)
    np.testing.assert_allclose(h, expected, atol=1e-9)
    nominal = robot_to_human(np.deg2rad(gen3.START_DEG))
    assert nominal[model.T4_Z] + nominal[model.SH_Z] == pytest.approx(90.0)


def test_training_ranges_land_in_comfortable_human_ranges(rng):
    h = robot_to_human(random_q(rng, 20000))
    lo = np.array([r[0] for r in ARM_RANGE_DEG])
    hi = np.array([r[1] for r in ARM_RANGE_DEG])
    assert np.all(h > lo) and np.all(h < hi)
    assert np.all(h > PLAUSIBLE_LOW_DEG) and np.all(h < PLAUSIBLE_HIGH_DEG)
    whole = robot_to_human(random_q(rng, 20000), NO_GIRDLE)
    assert whole[:, model.SH_X].min() == pytest.approx(-15.0, abs=0.5)  # abduction -15..90
    assert whole[:, model.SH_X].max() == pytest.approx(90.0, abs=0.5)
    assert whole[:, model.EL_Z].min() == pytest.approx(0.0, abs=0.5)  # elbow 0..60
    assert whole[:, model.EL_Z].max() == pytest.approx(60.0, abs=0.5)
    assert np.abs(whole[:, model.EL_Y]).max() < 91.0  # pronation within +-90 though J5 + J7 spans 360 deg
    assert whole[:, model.WR_Z].max() == pytest.approx(72.0, abs=1.0)  # wrist flexion up to 72 deg


def test_round_trip_is_exact_away_from_the_neutral_wrist(rng):
    q = random_q(rng, 5000)
    q = q[np.abs(np.rad2deg(q[:, 5])) > model.ALPHA_BLEND_DEG]
    back = human_to_robot(robot_to_human(q))
    np.testing.assert_allclose(back, q, atol=1e-9)
    h = robot_to_human(q)
    np.testing.assert_allclose(robot_to_human(human_to_robot(h)), h, atol=1e-9)


def test_straight_wrist_keeps_the_forearm_rotation_and_takes_alpha_from_the_reference(kin):
    q = np.deg2rad([10.0, 90.0, 20.0, -80.0, 120.0, 0.0, -90.0])  # alpha 90, wrist straight
    h = robot_to_human(q)
    guess = np.rad2deg(human_to_robot(h))
    assert guess[6] == pytest.approx(0.0)  # alpha is invisible: default 0
    assert guess[4] + guess[6] == pytest.approx(120.0 - 90.0)  # J5 + J7 (the pronation) is exact
    np.testing.assert_allclose(human_to_robot(h, reference_q=q), q, atol=1e-9)
    # J5 and J7 are coaxial there: the guess puts the tool where q does.
    assert np.linalg.norm(kin.tool_position(np.deg2rad(guess)) - kin.tool_position(q)) < 1e-3


def test_inverse_is_continuous_through_the_neutral_wrist():
    j6 = np.linspace(-15.0, 15.0, 601)  # a flexion through the straight wrist at alpha = 90
    q = np.tile(np.deg2rad([0.0, 90.0, 0.0, -60.0, 90.0, 0.0, -90.0]), (len(j6), 1))
    q[:, 5] = np.deg2rad(j6)
    back = np.rad2deg(human_to_robot(robot_to_human(q), reference_q=np.deg2rad(gen3.START_DEG)))
    assert np.abs(np.diff(back, axis=0)).max() < 2.0  # deg per 0.05 deg of J6: no jump in J5/J7


@pytest.mark.parametrize(("joint", "alpha", "moved"), [
    (0, 0.0, {model.T4_X, model.T4_Y, model.SH_X}),
    (1, 0.0, {model.T4_Z, model.SH_Z}),
    (2, 0.0, {model.SH_Y}),
    (3, 0.0, {model.EL_Z, model.EL_X}),
    (4, 0.0, {model.EL_Y, model.WR_Y}),
    (5, 90.0, {model.WR_Z}),
    (5, 45.0, {model.WR_X, model.WR_Z}),
    (5, 0.0, {model.WR_X}),
])
def test_each_robot_joint_drives_its_paper_motion_only(joint, alpha, moved):
    q0 = np.array(gen3.START_DEG, dtype=float)
    q0[4] += alpha
    q0[6] = -alpha
    q1 = q0.copy()
    q1[joint] += 20.0
    change = np.abs(robot_to_human(np.deg2rad(q1)) - robot_to_human(np.deg2rad(q0)))
    others = [i for i in range(12) if i not in moved]
    assert change[others].max() < 1e-9
    assert change[sorted(moved)].max() > 1.0


def test_j5_wraps_about_its_training_range_not_at_180():
    q = np.deg2rad([[0, 90, 0, -60, 179.9, -30, 0], [0, 90, 0, -60, 180.1, -30, 0]])
    h = robot_to_human(q)
    assert abs(h[1, model.EL_Y] - h[0, model.EL_Y]) < 0.2


def test_inverse_does_not_depend_on_how_the_shoulder_girdle_shares_the_motion(rng):
    q = random_q(rng, 1000)
    q[:, 5] = np.deg2rad(-40.0)  # away from the straight wrist
    girdle_heavy = dataclasses.replace(NOMINAL, girdle_abduction=0.4, girdle_flexion=0.3)
    np.testing.assert_allclose(human_to_robot(robot_to_human(q, girdle_heavy)), q, atol=1e-9)


def test_wrong_shapes_are_refused_with_the_shape_named():
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        robot_to_human(np.zeros(6))
    with pytest.raises(ValueError, match=r"\(\.\.\., 12\)"):
        human_to_robot(np.zeros(7))
    with pytest.raises(ValueError, match="gains"):
        Correspondence(gains=(1.0,) * 6)


# -- profiles -----------------------------------------------------------------------------------------------------


def test_there_are_four_profiles_and_an_unknown_one_lists_them():
    assert sorted(PROFILES) == [1, 2, 3, 4]
    with pytest.raises(KeyError, match="profiles: 1, 2, 3, 4"):
        get_profile(7)


def ramp(duration: float = 6.0, rate: float = 250.0) -> tuple[np.ndarray, np.ndarray]:
    """Rest, a smooth move of J1 and J4 over 2 s, rest."""
    t = np.arange(0.0, duration, 1.0 / rate)
    s = np.clip((t - 1.0) / 2.0, 0.0, 1.0)
    s = s * s * (3 - 2 * s)
    q = np.tile(np.deg2rad(gen3.START_DEG), (len(t), 1))
    q[:, 0] += np.deg2rad(60.0) * s
    q[:, 3] -= np.deg2rad(50.0) * s
    return t, q


@pytest.mark.parametrize("number", [1, 2, 3, 4])
def test_mimicry_is_sampled_at_the_profile_rate_and_stays_plausible(number):
    profile = get_profile(number)
    t, q = ramp()
    q_wild = q.copy()
    q_wild[:, 4] += np.deg2rad(400.0) * np.linspace(0, 1, len(t))  # far past any forearm's rotation
    t_h, a = profile.mimic(t, q_wild, np.random.default_rng(0))
    assert a.shape == (len(t_h), 12)
    assert np.all(np.diff(t_h) > 0)
    assert np.median(np.diff(t_h)) == pytest.approx(1.0 / profile.rate_hz, rel=0.02)
    assert t_h[-1] > t[-1] + profile.lag_s  # the person finishes after the robot
    assert not any(out_of_range(row) for row in a)
    assert np.all(a >= profile.range_low) and np.all(a <= profile.range_high)


def test_mimicry_trails_the_robot_by_the_reaction_lag_and_response():
    quiet = dataclasses.replace(get_profile(1), noise_deg=0.0, tremor_deg=0.0, amplitude_jitter=0.0,
                                lag_jitter_s=0.0)
    t, q = ramp()
    t_h, a = quiet.mimic(t, q, np.random.default_rng(1))
    target = quiet.pose(q)[:, model.EL_Z]  # elbow flexion the person aims at
    half = 0.5 * (target[0] + target[-1])
    robot_cross = t[np.argmax(target > half)]
    human_cross = t_h[np.argmax(a[:, model.EL_Z] > half)]
    delay = human_cross - robot_cross
    assert quiet.lag_s < delay < quiet.effective_delay_s + 0.03
    assert a[-1, model.EL_Z] == pytest.approx(target[-1], abs=0.05)  # settles where the robot stopped


def test_profile_3_swings_j1_with_the_trunk_and_girdle():
    q0 = np.deg2rad(gen3.START_DEG)
    q1 = q0.copy()
    q1[0] += np.deg2rad(60.0)
    d1 = get_profile(1).pose(q1) - get_profile(1).pose(q0)
    d3 = get_profile(3).pose(q1) - get_profile(3).pose(q0)
    assert d3[model.SH_X] < 0.6 * d1[model.SH_X]  # the glenohumeral joint shows much less of the swing
    assert d3[model.T4_X] > 1.3 * d1[model.T4_X]  # the girdle shows more
    assert d3[model.T4_X] + d3[model.SH_X] < 0.7 * 60.0  # part of it is in the trunk, which no angle sees


def test_mimicry_is_reproducible_from_the_seed():
    t, q = ramp()
    a1 = get_profile(2).mimic(t, q, np.random.default_rng(5))
    a2 = get_profile(2).mimic(t, q, np.random.default_rng(5))
    a3 = get_profile(2).mimic(t, q, np.random.default_rng(6))
    np.testing.assert_array_equal(a1[1], a2[1])
    assert not np.array_equal(a1[0], a3[0])


def test_mimic_refuses_mismatched_or_unordered_input():
    t, q = ramp()
    with pytest.raises(ValueError, match="must match"):
        get_profile(1).mimic(t, q[:-1], np.random.default_rng(0))
    with pytest.raises(ValueError, match="increasing"):
        get_profile(1).mimic(t[::-1], q, np.random.default_rng(0))
