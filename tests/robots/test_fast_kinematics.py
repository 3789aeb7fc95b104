"""The compiled tool pose against Pinocchio: the same translation and the same quaternion (sign included)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from app.core.jit import interpreted
from app.robots.description import get_robot
from app.robots.fast_kinematics import ToolPoseKernel, _tool_pose, pack_chain
from app.robots.kinematics import Kinematics

ROBOTS = ["gen3", "panda", "xarm7"]


def _reference(kin: Kinematics, q: np.ndarray) -> np.ndarray:
    pose = kin.tool_pose(q)
    quat = pin.Quaternion(pose.rotation)
    return np.array([*pose.translation, quat.w, quat.x, quat.y, quat.z])


def _branch(rotation: np.ndarray) -> str:
    """Which branch of Eigen's matrix-to-quaternion conversion `rotation` takes."""
    m = rotation
    if m[0, 0] + (m[1, 1] + m[2, 2]) > 0:
        return "trace"
    i = 1 if m[1, 1] > m[0, 0] else 0
    return "diag" + str(2 if m[2, 2] > m[i, i] else i)


def _assert_same_pose(got: np.ndarray, ref: np.ndarray) -> None:
    assert np.abs(got[:3] - ref[:3]).max() <= 1e-12  # m
    assert np.abs(got[3:] - ref[3:]).max() <= 1e-12  # the same quaternion, not its negative


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request) -> tuple[Kinematics, ToolPoseKernel]:
    kin = Kinematics(get_robot(request.param))
    return kin, ToolPoseKernel(kin)


def _random_configurations(kin: Kinematics, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    qs = rng.uniform(kin.lower, kin.upper, size=(n, kin.desc.dof))
    continuous = np.array(kin.desc.continuous, dtype=bool)
    if continuous.any():  # gen3: its continuous joints far beyond +-pi (and beyond the soft limits)
        wide = rng.uniform(-20.0, 20.0, size=(n // 4, kin.desc.dof))
        qs[: n // 4, continuous] = wide[:, continuous]
    return qs


def test_random_configurations_match_pinocchio_compiled_and_interpreted(robot):
    kin, fast = robot
    source = interpreted(_tool_pose)
    out, out_py = np.empty(7), np.empty(7)
    branches = set()
    for q in _random_configurations(kin, 1000, seed=7):
        ref = _reference(kin, q)
        fast.pose_into(q, out)
        _assert_same_pose(out, ref)
        source(fast.params, q, out_py)
        _assert_same_pose(out_py, ref)
        branches.add(_branch(kin.tool_pose(q).rotation))
    assert branches == {"trace", "diag0", "diag1", "diag2"}  # every branch of the quaternion conversion ran


def test_right_angle_configurations_keep_the_quaternion_sign(robot):
    """Joints at multiples of pi/2 give tool rotations of exactly 180 deg (trace -1) and equal diagonal entries
    (branch boundaries of the conversion, where a rounding difference would flip the quaternion's sign)."""
    kin, fast = robot
    branches = set()
    half_turns = 0
    for combo in itertools.product([0.0, np.pi / 2, -np.pi / 2, np.pi], repeat=4):
        q = np.zeros(kin.desc.dof)
        q[[0, 2, 4, 6]] = combo
        q = np.clip(q, kin.lower, kin.upper)
        _assert_same_pose(fast.pose(q), _reference(kin, q))
        rotation = kin.tool_pose(q).rotation
        branches.add(_branch(rotation))
        half_turns += bool(abs(np.trace(rotation) + 1.0) < 1e-9)
    assert branches & {"diag0", "diag1", "diag2"}
    if kin.desc.name != "panda":  # panda's hand sits at a fixed 45 deg and its joint 4 cannot reach 0
        assert half_turns > 0


def test_pose_accepts_array_likes_and_checks_lengths(robot):
    kin, fast = robot
    home = list(kin.desc.home)
    assert np.array_equal(fast.pose(home), fast.pose(np.array(home)))
    _assert_same_pose(fast.pose(np.asarray(home)), _reference(kin, np.asarray(home)))
    with pytest.raises(ValueError, match="wrong length"):
        fast.pose(np.zeros(kin.desc.dof - 1))
    with pytest.raises(ValueError, match="7 values"):
        fast.pose_into(np.zeros(kin.desc.dof), np.empty(6))


_URDF = """<?xml version="1.0"?>
<robot name="test_arm">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 0.0 0.2" rpy="0.3 -0.2 0.1"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="{second}"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.0 0.3 0.0" rpy="1.0 0.4 -0.7"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.2 0.0 0.1" rpy="0.0 0.5 0.0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.0 0.0 0.25" rpy="-0.6 0.0 1.2"/><axis xyz="0 0 -1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l4"/><child link="tool"/>
    <origin xyz="0.01 0.02 0.12" rpy="0.2 0.3 0.4"/></joint>
</robot>
"""


def _test_arm(tmp_path, second: str = "revolute") -> Kinematics:
    urdf = tmp_path / f"test_arm_{second}.urdf"
    urdf.write_text(_URDF.format(second=second))
    base = get_robot("gen3")
    n = 4
    desc = replace(base, name="test_arm", urdf_path=urdf, joint_names=("j1", "j2", "j3", "j4"),
                   lower=(-3.0,) * n, upper=(3.0,) * n, velocity_limits=(1.0,) * n, acceleration_limits=(1.0,) * n,
                   home=(0.0,) * n, training_ranges=((-1.0, 1.0),) * n, start=(0.0,) * n, tool_frame="tool",
                   base_frame="base", continuous=(False,) * n)
    return Kinematics(desc)


def test_unaligned_and_x_y_axes_match_pinocchio(tmp_path, rng):
    kin = _test_arm(tmp_path)
    kinds = {kin.model.joints[j].shortname() for j in range(1, kin.model.njoints)}
    assert {"JointModelRevoluteUnaligned", "JointModelRX", "JointModelRY"} <= kinds
    fast = ToolPoseKernel(kin)
    for q in rng.uniform(-3.0, 3.0, size=(500, 4)):
        _assert_same_pose(fast.pose(q), _reference(kin, q))


def test_a_prismatic_joint_is_refused_at_construction(tmp_path):
    kin = _test_arm(tmp_path, second="prismatic")
    with pytest.raises(ValueError, match=r"'j2' is a JointModelP"):
        ToolPoseKernel(kin)


def test_unbounded_joints_read_cos_and_sin(rng):
    """Unbounded revolute joints (configuration (cos, sin)) on a hand-built model, and a branch off the chain."""
    continuous = pin.buildModelFromXML(
        '<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="continuous"><parent link="a"/>'
        '<child link="b"/><axis xyz="0.48 -0.6 0.64"/></joint></robot>').joints[1]
    model = pin.Model()
    pin.seed(3)
    parent = 0
    for joint in (pin.JointModelRUBZ(), pin.JointModelRX(), continuous, pin.JointModelRUBX(), pin.JointModelRUBY()):
        parent = model.addJoint(parent, joint, pin.SE3.Random(), f"j{parent + 1}")
    model.addJoint(2, pin.JointModelRZ(), pin.SE3.Random(), "side")  # not on the tool's chain
    frame = model.addFrame(pin.Frame("tool", parent, 0, pin.SE3.Random(), pin.FrameType.OP_FRAME))
    data = model.createData()
    params = pack_chain(model, frame)
    out = np.empty(7)
    for _ in range(300):
        q = pin.randomConfiguration(model, -4.0 * np.ones(model.nq), 4.0 * np.ones(model.nq))
        pin.framesForwardKinematics(model, data, q)
        pose = data.oMf[frame]
        quat = pin.Quaternion(pose.rotation)
        _tool_pose(params, q, out)
        _assert_same_pose(out, np.array([*pose.translation, quat.w, quat.x, quat.y, quat.z]))
