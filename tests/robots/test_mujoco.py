"""MujocoGen3: the same kinematics as Pinocchio, the stated dynamics, servo lag, gravity, contact, a 1 kHz thread."""

from __future__ import annotations

import subprocess
import sys
import time

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.errors import DeviceNotConnectedError, EmbodyError
from app.robots import gen3 as table
from app.robots import gen3_dynamics
from app.robots.description import get_robot
from app.robots.factory import make_driver
from app.robots.mjcf_builder import build_gen3_mjcf, cell_from_scene, quat_from_rpy
from app.robots.mujoco_sim import MujocoGen3
from app.robots.workcell import Box, Cylinder, Plane, Pose, Scene, Sphere, default_scene
from tests.hypothesis_profiles import examples


@pytest.fixture
def arm(gen3):
    with MujocoGen3(gen3, realtime=False) as robot:
        yield robot


def _rotation_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0)))


def _quat_matrix(wxyz) -> np.ndarray:
    w, x, y, z = wxyz
    return pin.Quaternion(w, x, y, z).toRotationMatrix()


def test_measured_tool_pose_equals_pinocchio_on_1000_random_configurations(arm, gen3, kin, rng):
    lo, hi = gen3.limits()
    worst_mm = worst_rad = 0.0
    for _ in range(1000):
        q = rng.uniform(lo, hi)
        arm.reset(q)
        state = arm.read_state()
        expected = kin.tool_pose(q)
        worst_mm = max(worst_mm, 1000 * float(np.linalg.norm(np.array(state.tool.xyz) - expected.translation)))
        worst_rad = max(worst_rad, _rotation_error(_quat_matrix(state.tool.quat_wxyz), expected.rotation))
        assert np.array_equal(state.q, q)
    assert worst_mm < 1.0 and worst_rad < 0.01, (worst_mm, worst_rad)


def test_known_configurations_of_gen3_md(arm):
    arm.reset(np.zeros(7))
    assert arm.read_state().tool.xyz == pytest.approx((0.0, -0.0249, 1.1874), abs=1e-4)
    arm.reset(np.deg2rad(table.HOME_DEG))
    state = arm.read_state()
    assert state.tool.xyz == pytest.approx((0.4567, 0.0014, 0.4337), abs=1e-4)
    assert np.abs(np.array(state.tool.quat_wxyz)).tolist() == pytest.approx([0.5] * 4, abs=1e-3)


def test_the_model_carries_the_stated_dynamics(arm):
    m = arm.model
    assert m.opt.timestep == pytest.approx(0.001)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.gravity.tolist() == pytest.approx([0.0, 0.0, -9.81])
    for i, link in enumerate(table.LINKS[:-1]):
        assert m.body(link).mass[0] == pytest.approx(gen3_dynamics.INERTIALS[i].mass)
        assert m.body(link).ipos.tolist() == pytest.approx(list(gen3_dynamics.INERTIALS[i].com), abs=1e-9)
        ixx, iyy, izz, *_ = gen3_dynamics.INERTIALS[i].inertia
        assert float(np.sum(m.body(link).inertia)) == pytest.approx(ixx + iyy + izz, rel=1e-6)  # the trace
    for j, servo in enumerate(gen3_dynamics.SERVOS):
        assert m.actuator_gainprm[j, 0] == servo.kp
        assert m.actuator_biasprm[j, 1:3].tolist() == [-servo.kp, -servo.kv]
        assert m.actuator_forcerange[j].tolist() == [-servo.torque_limit, servo.torque_limit]
        assert m.dof_damping[j] == gen3_dynamics.JOINT_DAMPING
    assert [servo.torque_limit for servo in gen3_dynamics.SERVOS] == [105, 105, 105, 105, 52, 52, 52]


def test_servo_lags_the_command_then_settles_on_it(arm, gen3):
    start = arm.read_state().q
    target = start + np.array([0.2, -0.2, 0.2, 0.2, -0.2, 0.2, 0.2])
    arm.send_target(target)
    after_20ms = arm.step(20)
    assert np.all(np.abs(after_20ms.q - start) > 0.01)  # moving...
    assert np.all(np.abs(after_20ms.q - target) > 0.05)  # ...but well behind the command
    settled = arm.step(2000)
    assert np.max(np.abs(settled.q - target)) < 0.01  # within the gravity offset of the servos
    assert np.max(np.abs(settled.dq)) < 1e-3
    assert np.array_equal(settled.q_target, target)


def test_gravity_pulls_and_the_servo_torques_hold_it_as_pinocchio_predicts(arm, gen3):
    """At rest the servo torques are the gravity torques of Kinova's inertials (Pinocchio's RNEA on them)."""
    q = np.array(gen3.start)
    arm.reset(q)
    state = arm.step(3000)
    assert np.max(np.abs(state.dq)) < 1e-4
    model = pin.buildModelFromUrdf(str(gen3.urdf_path))
    for i, link in enumerate(table.LINKS[1:-1]):
        inertial = gen3_dynamics.INERTIALS[i + 1]
        ixx, iyy, izz, ixy, ixz, iyz = inertial.inertia
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        model.inertias[model.getJointId(table.JOINTS[i].name)] = pin.Inertia(inertial.mass, np.array(inertial.com),
                                                                           tensor)
        assert link == table.JOINTS[i].child
    gravity = pin.computeGeneralizedGravity(model, model.createData(), state.q)
    assert state.tau is not None
    assert np.allclose(state.tau, gravity, atol=0.02 * np.max(np.abs(gravity))), (state.tau, gravity)
    assert abs(gravity[1]) > 5.0  # the shoulder carries real weight: the test would see a missing gravity
    sag = state.q - q
    assert np.allclose(sag, -gravity / np.array([s.kp for s in gen3_dynamics.SERVOS]), atol=1e-4)


@settings(max_examples=examples(20), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7), min_size=1, max_size=4),
       st.integers(5, 200))
def test_torques_stay_within_the_limits_and_joints_within_their_range(arm, gen3, jumps, hold_steps):
    """Whatever the targets (jumps of up to 1 rad per joint), no servo exceeds its torque limit and no joint
    leaves its hard range. Each example starts from the arm at rest in its start pose: the arm is one for all
    examples, and an example's outcome must not depend on where the one before left it (hypothesis calls that
    flaky and cannot shrink it)."""
    limits = np.array([s.torque_limit for s in gen3_dynamics.SERVOS])
    lo, hi = gen3.limits()
    arm.reset(gen3.start)
    for jump in jumps:
        arm.send_target(arm.read_state().q + np.array(jump))
        for _ in range(hold_steps // 5):
            state = arm.step(5)
            assert np.all(np.abs(state.tau) <= limits + 1e-9)
            assert np.all(state.q >= lo - 0.02) and np.all(state.q <= hi + 0.02)


def test_the_table_stops_the_arm_and_the_contact_is_reported(arm, gen3, kin):
    """Commanded through the table top, the tool stops on it: contacts name the link and the table."""
    q_above = np.deg2rad([0.0, 95.0, 0.0, 130.0, 0.0, 80.0, 0.0])
    q_touch = np.deg2rad([0.0, 110.0, 0.0, 105.0, 0.0, 80.0, 0.0])
    arm.reset(q_above)
    assert kin.tool_pose(q_above).translation[2] > 0.1
    assert kin.tool_pose(q_touch).translation[2] < -0.04  # the command is well below the table top...
    assert abs(kin.tool_pose(q_touch).translation[0] - 0.05) < 0.2  # ...and above the table
    arm.send_target(q_touch)
    state = arm.step(3000)
    assert state.contacts, "no contact reported"
    assert {c.other for c in state.contacts} == {"table"}
    assert all(c.link in table.LINKS and c.force > 0 for c in state.contacts)
    assert state.tool.xyz[2] > -0.005  # on the table, not through it
    assert np.linalg.norm(np.array(state.tool.xyz) - kin.tool_pose(q_touch).translation) > 0.03


def test_a_cell_without_the_table_lets_the_arm_through():
    shelf = Box(name="shelf", shape="box", size=(0.2, 0.2, 0.2), pose=Pose(xyz=(2.0, 0.0, 0.0)))
    with MujocoGen3(realtime=False, scene=Scene(objects=[shelf])) as robot:
        robot.reset(np.deg2rad([0.0, 95.0, 0.0, 130.0, 0.0, 80.0, 0.0]))
        robot.send_target(np.deg2rad([0.0, 110.0, 0.0, 105.0, 0.0, 80.0, 0.0]))
        state = robot.step(3000)
    assert state.contacts == () and state.tool.xyz[2] < -0.04


def test_realtime_thread_integrates_at_1khz_and_reports_measured_time(gen3):
    with MujocoGen3(gen3, control_rate_hz=250.0) as robot:
        s0, steps0, t0 = robot.read_state(), robot.steps, time.monotonic()
        robot.send_target(s0.q + 0.1)
        time.sleep(1.0)
        s1, steps1, t1 = robot.read_state(), robot.steps, time.monotonic()
    rate = (steps1 - steps0) / (t1 - t0)
    assert 500 <= rate <= 1010, rate  # the floor; 1,000 unless a stall of > 50 ms skipped steps
    assert 0.9 <= s1.t - s0.t <= 1.1
    assert np.max(np.abs(s1.q - (s0.q + 0.1))) < 0.02


def test_not_connected_and_bad_targets_are_refused(gen3):
    robot = MujocoGen3(gen3, realtime=False)
    with pytest.raises(DeviceNotConnectedError):
        robot.read_state()
    with pytest.raises(DeviceNotConnectedError):
        robot.send_target(np.zeros(7))
    with robot:
        before = robot.read_state().q_target
        with pytest.raises(ValueError, match="shape"):
            robot.send_target(np.zeros(6))
        with pytest.raises(ValueError, match="non-finite"):
            robot.send_target(np.array([0, 0, np.nan, 0, 0, 0, 0.0]))
        assert np.array_equal(robot.read_state().q_target, before)
        lo, hi = gen3.limits()
        assert np.array_equal(robot.send_target(hi + 1.0), hi)
        with pytest.raises(EmbodyError, match="realtime=False"):
            MujocoGen3(gen3).step()
    robot.disconnect()  # twice is fine


def test_other_arms_and_slow_physics_are_refused_with_a_clear_error():
    with pytest.raises(EmbodyError, match="Gen3 only"):
        MujocoGen3(get_robot("panda"))
    with pytest.raises(ValueError, match="500 Hz"):
        MujocoGen3(physics_rate_hz=200.0)
    with pytest.raises(ValueError, match="timestep"):
        build_gen3_mjcf(timestep=0.0)


def test_factory_and_settings_build_it(monkeypatch):
    from app.core.config import Settings

    assert isinstance(make_driver("mujoco", realtime=False), MujocoGen3)
    monkeypatch.setenv("EMBODY_DRIVER", "mujoco")
    assert Settings().driver == "mujoco"


def test_serve_with_an_unknown_driver_says_so_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--driver", "bullet", "--no-viser"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["embody serve: unknown driver kind 'bullet'; kinds: sim, mujoco, ros2"]


def test_quat_from_rpy_matches_pinocchio(rng):
    for _ in range(50):
        rpy = rng.uniform(-np.pi, np.pi, 3)
        w, x, y, z = quat_from_rpy(tuple(rpy))
        assert np.allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), pin.rpy.rpyToMatrix(rpy), atol=1e-12)


def test_the_workcell_objects_become_contact_geometry():
    """Each enabled workcell object is a solid the arm stops on; a disabled one is not there."""
    q_above = np.deg2rad([0.0, 95.0, 0.0, 130.0, 0.0, 80.0, 0.0])
    q_low = np.deg2rad([0.0, 110.0, 0.0, 105.0, 0.0, 80.0, 0.0])
    raised_floor = Plane(name="raised_floor", shape="plane", pose=Pose(xyz=(0.0, 0.0, 0.03)))
    ball = Sphere(name="ball", shape="sphere", radius=0.05, pose=Pose(xyz=(1.5, 0.0, 0.5)))
    post = Cylinder(name="post", shape="cylinder", radius=0.05, length=0.4, pose=Pose(xyz=(-1.5, 0.0, 0.2)),
                    enabled=False)
    scene = Scene(objects=[raised_floor, ball, post])
    assert [g.name for g in cell_from_scene(scene)] == ["raised_floor", "ball"]
    with MujocoGen3(realtime=False, scene=scene) as robot:
        robot.reset(q_above)
        robot.send_target(q_low)
        state = robot.step(3000)
        names = {robot.model.geom(g).name for g in range(robot.model.ngeom)}
    assert {"cell/raised_floor", "cell/ball"} <= names and "cell/post" not in names
    assert {c.other for c in state.contacts} == {"raised_floor"}
    assert state.tool.xyz[2] > 0.025  # stopped on the raised floor, above where the table top would be
    assert [g.name for g in cell_from_scene(default_scene())] == [o.name for o in default_scene().objects]
