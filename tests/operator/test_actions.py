"""The 86 demonstration actions: what they are, where they go, how they are played."""

from __future__ import annotations

import numpy as np
import pytest

from app.operator import model
from app.operator.actions import ACTION_NAMES, ACTIONS, BASE_POSES, _build, action_trajectory, get_action
from app.operator.model import robot_to_human
from app.operator.profiles import ARM_RANGE_DEG
from app.robots import gen3

LO = np.array([r[0] for r in gen3.TRAINING_RANGES_DEG])
HI = np.array([r[1] for r in gen3.TRAINING_RANGES_DEG])

# The angles each single-joint motion may change (the others must stay put).
MOTION_ANGLES = {
    "shoulder": {model.T4_X, model.T4_Y, model.SH_X},
    "flexion": {model.T4_Z, model.SH_Z},
    "rotation": {model.SH_Y},
    "elbow": {model.EL_Z, model.EL_X},
    "forearm": {model.EL_Y, model.WR_Y},
    "wrist-flexion": {model.WR_Z},
    "wrist-deviation": {model.WR_X},
    "wrist-diagonal": {model.WR_X, model.WR_Z},
}


def test_there_are_the_papers_74_single_and_12_multi_joint_actions_with_unique_names():
    assert len(ACTIONS) == 86
    assert sum(a.kind == "single" for a in ACTIONS) == 74
    assert sum(a.kind == "multi" for a in ACTIONS) == 12
    assert len(set(ACTION_NAMES)) == 86
    assert [a.id for a in ACTIONS] == list(range(86))


def test_every_via_point_lies_inside_the_training_ranges():
    for action in ACTIONS:
        via = np.array(action.via_deg)
        assert np.all(via >= LO - 1e-9) and np.all(via <= HI + 1e-9), action.name
        np.testing.assert_array_equal(via[0], via[-1])  # there and back


def test_no_action_rests_with_a_straight_wrist_where_j7_is_invisible():
    for action in ACTIONS:
        bends = np.abs(np.array(action.via_deg)[:, 5])
        assert bends.min() >= 15.0, action.name


def test_single_joint_actions_change_one_human_motion_only():
    for action in (a for a in ACTIONS if a.kind == "single"):
        start, target = robot_to_human(action.via_rad[:2])
        change = np.abs(target - start)
        allowed = MOTION_ANGLES[action.motion]
        others = [i for i in range(12) if i not in allowed]
        assert change[others].max() < 1e-6, action.name
        assert change[sorted(allowed)].max() >= 5.0, action.name


def test_each_motion_is_shown_in_both_directions_and_the_forward_pose_is_the_start():
    for motion, words in (("shoulder", "abduction"), ("elbow", "elbow-flexion"), ("forearm", "pronation"),
                          ("wrist-flexion", "wrist-flexion"), ("wrist-deviation", "ulnar")):
        names = [a.name for a in ACTIONS if a.motion == motion]
        assert any(words in n for n in names) and any(words not in n for n in names), motion
    assert BASE_POSES["forward"] == gen3.START_DEG
    assert get_action("shoulder-abduction-60@forward").via_deg[1][0] == 60.0


def test_multi_joint_actions_move_several_joints_and_can_be_mimicked():
    lo = np.array([r[0] for r in ARM_RANGE_DEG])
    hi = np.array([r[1] for r in ARM_RANGE_DEG])
    for action in (a for a in ACTIONS if a.kind == "multi"):
        start, end = np.array(action.via_deg[:2])
        assert (np.abs(end - start) >= 15.0).sum() >= 3, action.name
        path = start + np.linspace(0, 1, 21)[:, None] * (end - start)
        h = robot_to_human(np.deg2rad(path))
        assert np.all(h > lo) and np.all(h < hi), action.name
    assert [a.via_deg for a in _build()] == [a.via_deg for a in ACTIONS]  # fixed by its own seed


def test_unknown_action_lists_the_valid_names():
    with pytest.raises(KeyError, match="multi-joint-12"):
        get_action("wave")


def test_trajectories_rest_at_the_start_and_respect_the_joint_limits():
    rate = 250.0
    total = 0.0
    for action in ACTIONS:
        t, q = action_trajectory(action, rate)
        total += t[-1]
        np.testing.assert_allclose(q[0], action.start_rad)
        np.testing.assert_allclose(q[-1], action.start_rad)
        assert np.abs(np.diff(q, axis=0)).max() * rate <= gen3.VELOCITY_LIMIT * 1.02, action.name
        reached = np.min(np.abs(q - action.via_rad[1]).max(axis=1))
        assert reached < 1e-6, action.name
    # About 15,000 40-Hz pairs in all, as in the paper (15,043).
    assert 13500 < total * 40 < 16500
