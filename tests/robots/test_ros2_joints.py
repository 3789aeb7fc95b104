"""Joints on the ROS 2 link: found by name, continuous ones unwrapped (app/robots/ros2_joints.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.robots.ros2_joints import BadJointState, JointMap, unwrap, wrap_pi

NAMES = tuple(f"joint_{i}" for i in range(1, 8))
CONTINUOUS = np.array([True, False, True, False, True, False, True])
angles = st.floats(-40.0, 40.0, allow_nan=False)


def test_wrap_pi_maps_to_minus_pi_exclusive_pi_inclusive():
    np.testing.assert_allclose(wrap_pi(np.array([0.0, math.pi, -math.pi, 3 * math.pi, 1.5 * math.pi])),
                               [0.0, math.pi, math.pi, math.pi, -0.5 * math.pi], atol=1e-12)


@given(reference=angles, offset=st.floats(-math.pi + 1e-6, math.pi - 1e-6))
def test_a_wrapped_angle_unwraps_to_the_true_one_near_its_reference(reference, offset):
    true = reference + offset  # the joint is within half a turn of where it was told to be
    wrapped = float(wrap_pi(np.array([true]))[0])
    assert -math.pi < wrapped <= math.pi
    got = unwrap(np.array([wrapped]), np.array([reference]), np.array([True]))[0]
    assert got == pytest.approx(true, abs=1e-9)


@given(q=st.lists(angles, min_size=7, max_size=7), ref=st.lists(angles, min_size=7, max_size=7))
def test_only_continuous_joints_are_moved_and_only_by_whole_turns(q, ref):
    q, ref = np.array(q), np.array(ref)
    out = unwrap(q, ref, CONTINUOUS)
    np.testing.assert_array_equal(out[~CONTINUOUS], q[~CONTINUOUS])
    turns = (out[CONTINUOUS] - q[CONTINUOUS]) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    assert np.all(np.abs(out[CONTINUOUS] - ref[CONTINUOUS]) <= math.pi + 1e-9)


def test_joints_are_picked_by_name_whatever_the_order_and_extra_joints():
    joints = JointMap(NAMES)
    names = ["finger", *reversed(NAMES)]
    position = [9.0, *[float(7 - i) for i in range(7)]]  # joint_7 = 7.0 ... joint_1 = 1.0
    m = joints.pick(names, position, [], [0.5] * 8)
    np.testing.assert_array_equal(m.position, np.arange(1.0, 8.0))
    assert m.velocity is None
    np.testing.assert_array_equal(m.effort, [0.5] * 7)


@pytest.mark.parametrize(("names", "position", "velocity", "match"), [
    (NAMES[:6], [0.0] * 6, [], "joint_7 missing"),
    (NAMES, [0.0] * 6, [], "7 names has 6 position values"),
    (NAMES, [0.0] * 7, [0.0] * 3, "7 names has 3 velocity values"),
    ((*NAMES, "joint_1"), [0.0] * 8, [], "names a joint twice"),
    (NAMES, [0.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0], [], "non-finite positions for joint_2"),
])
def test_a_joint_state_the_arm_cannot_use_is_refused_with_the_reason(names, position, velocity, match):
    with pytest.raises(BadJointState, match=match):
        JointMap(NAMES).pick(names, position, velocity, [])
