"""Gen3 kinematics against the figures in shared/gen3.md, finite differences and IK round trips."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from app.robots.kinematics import Kinematics, UnknownFrameError, pose_errors, rpy_pose
from app.robots.urdf_builder import build_gen3_urdf


def test_shipped_urdf_matches_the_table(gen3):
    assert gen3.urdf_path.read_text() == build_gen3_urdf(), "regenerate with `embody robot urdf`"


@pytest.mark.parametrize(
    ("q_deg", "xyz", "quat_wxyz"),
    [
        ((0, 0, 0, 0, 0, 0, 0), (0.0, -0.0249, 1.1874), (1.0, 0.0, 0.0, 0.0)),
        ((0, 15, 180, -130, 0, 55, 90), (0.4567, 0.0014, 0.4337), (0.5, 0.5, 0.5, 0.5)),
    ],
)
def test_known_configurations_land_where_gen3_md_says(kin, q_deg, xyz, quat_wxyz):
    pose = kin.tool_pose(np.deg2rad(q_deg))
    assert np.linalg.norm(pose.translation - np.array(xyz)) < 1e-3
    w, x, y, z = quat_wxyz
    expected = pin.Quaternion(w, x, y, z).toRotationMatrix()
    assert np.linalg.norm(pin.log3(pose.rotation.T @ expected)) < 0.01


def test_home_orientation_is_roll_90_pitch_0_yaw_90(kin, gen3):
    rpy = pin.rpy.matrixToRpy(kin.tool_pose(np.array(gen3.home)).rotation)
    assert np.allclose(np.rad2deg(rpy), (90, 0, 90), atol=0.5)


def test_every_link_frame_is_reported(kin):
    poses = kin.link_poses(np.zeros(7))
    assert {"base_link", "shoulder_link", "bracelet_link", "end_effector_link"} <= set(poses)
    assert poses["shoulder_link"].translation[2] == pytest.approx(0.15643, abs=1e-6)


def test_unknown_frame_lists_the_valid_ones(kin):
    with pytest.raises(UnknownFrameError, match="bracelet_link"):
        kin.frame_id("gripper")


@pytest.mark.parametrize("reference", ["local", "world"])
def test_tool_jacobian_matches_finite_differences(kin, gen3, rng, reference):
    lo, hi = gen3.training_bounds()
    eps = 1e-6
    for _ in range(20):
        q = rng.uniform(lo, hi)
        jac = kin.tool_jacobian(q, reference=reference)
        base = kin.tool_pose(q)
        numeric = np.zeros((6, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = eps
            moved = kin.tool_pose(q + dq)
            if reference == "local":
                numeric[:, j] = pin.log6(base.actInv(moved)).vector / eps
            else:
                numeric[:3, j] = (moved.translation - base.translation) / eps
                numeric[3:, j] = pin.log3(moved.rotation @ base.rotation.T) / eps
        assert np.allclose(jac, numeric, atol=1e-5), np.abs(jac - numeric).max()


def test_ik_round_trip_on_1000_random_poses_inside_the_training_ranges(kin, gen3):
    rng = np.random.default_rng(7)
    lo, hi = gen3.training_bounds()
    seed = (lo + hi) / 2
    successes, pos_errors, ori_errors = 0, [], []
    for _ in range(1000):
        target = kin.tool_pose(rng.uniform(lo, hi))
        result = kin.ik(target, seed, posture=seed, damping=1e-2, max_step=0.5)
        if not result.success:
            result = kin.ik_with_restarts(target, seed, rng, lower=lo, upper=hi, damping=1e-2)
        reached = kin.tool_pose(result.q)
        pos, ori = pose_errors(reached, target)
        if result.success:
            successes += 1
            pos_errors.append(pos)
            ori_errors.append(ori)
        assert np.all(result.q >= kin.lower - 1e-12) and np.all(result.q <= kin.upper + 1e-12)
    assert successes >= 990
    assert max(pos_errors) <= 1e-3
    assert max(ori_errors) <= 0.01


def test_ik_stays_inside_the_bounds_it_is_given(kin, gen3):
    lo, hi = gen3.training_bounds()
    target = kin.tool_pose((lo + hi) / 2 + 0.1)
    result = kin.ik_with_restarts(target, hi + 1.0, np.random.default_rng(3), lower=lo, upper=hi, damping=1e-2)
    assert result.success
    assert np.all(result.q >= lo) and np.all(result.q <= hi)


def test_unreachable_pose_is_reported_as_failure(kin):
    far = rpy_pose(np.array([3.0, 0.0, 0.5]), np.zeros(3))
    result = kin.ik(far, np.zeros(7), max_iterations=50)
    assert not result.success
    assert result.position_error > 1.0


def test_rpy_pose_builds_the_documented_home_orientation(kin, gen3):
    home = kin.tool_pose(np.array(gen3.home))
    rebuilt = rpy_pose(home.translation, np.deg2rad([90, 0, 90]))
    assert pose_errors(home, rebuilt)[1] < 0.01


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _urdf_chain_fk(urdf_path, tool: str, q_by_joint: dict[str, float]) -> np.ndarray:
    """The tool link's 4x4 pose in the URDF's root link, by hand: the XML's joints from the tool up to the root,
    each `origin` (xyz, then rpy as Rz(yaw) Ry(pitch) Rx(roll)) times its rotation about `axis`."""
    import xml.etree.ElementTree as ET

    joints = {j.find("child").get("link"): j for j in ET.parse(urdf_path).getroot().findall("joint")}
    transform = np.eye(4)
    link = tool
    while link in joints:
        j = joints[link]
        origin = j.find("origin")
        xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
        r, p, y = (float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split())
        step = np.eye(4)
        step[:3, :3] = _rot(np.array([0, 0, 1.0]), y) @ _rot(np.array([0, 1.0, 0]), p) @ _rot(np.array([1.0, 0, 0]), r)
        step[:3, 3] = xyz
        if j.get("type") in ("revolute", "continuous"):
            axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
            motion = np.eye(4)
            motion[:3, :3] = _rot(axis / np.linalg.norm(axis), q_by_joint[j.get("name")])
            step = step @ motion
        else:
            assert j.get("type") == "fixed", f"{j.get('name')}: {j.get('type')} joint in the arm chain"
        transform = step @ transform
        link = j.find("parent").get("link")
    return transform


@pytest.mark.parametrize("name", ["panda", "xarm7"])
def test_other_arms_are_configuration_not_code(name):
    """Pinocchio's FK of each arm against its URDF's own joint chain multiplied out by hand, at 50 random
    configurations inside the limits, plus the Jacobian against finite differences of that hand FK."""
    from app.robots.description import get_robot

    desc = get_robot(name)
    kin = Kinematics(desc)
    assert kin.model.nq == 7
    lo, hi = desc.limits()
    rng = np.random.default_rng(11)
    for q in [np.array(desc.home)] + [rng.uniform(lo, hi) for _ in range(50)]:
        expected = _urdf_chain_fk(desc.urdf_path, desc.tool_frame, dict(zip(desc.joint_names, q, strict=True)))
        pose = kin.tool_pose(q)
        np.testing.assert_allclose(pose.translation, expected[:3, 3], atol=1e-9)
        np.testing.assert_allclose(pose.rotation, expected[:3, :3], atol=1e-9)
    eps = 1e-6
    jac = kin.tool_jacobian(q, reference="world")
    for k in range(7):
        dq = np.zeros(7)
        dq[k] = eps
        moved = _urdf_chain_fk(desc.urdf_path, desc.tool_frame, dict(zip(desc.joint_names, q + dq, strict=True)))
        np.testing.assert_allclose(jac[:3, k], (moved[:3, 3] - expected[:3, 3]) / eps, atol=1e-5)


def test_unknown_robot_lists_the_registered_ones():
    from app.core.errors import UnknownRobotError
    from app.robots.description import get_robot

    with pytest.raises(UnknownRobotError, match="gen3, panda, xarm7"):
        get_robot("ur5")
