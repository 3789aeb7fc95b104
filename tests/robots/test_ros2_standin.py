"""The stand-in robot (`embody robot ros2`): the trajectory controller's rules, then `Ros2Arm` driving it over
real DDS, two processes on the loopback interface.

The follower is checked against what ros2_controllers' joint_trajectory_controller does with a message on its
topic (its refusals and their log lines, linear interpolation from the current state, replacement, the short
way round a continuous joint). Over DDS: the driver's commands all arrive (none lost) and the arm follows
them through +-pi; the e-stop's point holds it; the URDF is latched on /robot_description; a stand-in killed
and restarted is a stale link that resumes only through a reset.
"""

from __future__ import annotations

import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.robots.description import get_robot
from app.robots.ros2_driver import LINK_UP, STALE, STATE_BACK, Ros2Arm
from app.robots.ros2_link import Ros2ArmConfig
from app.robots.ros2_standin import TrajectoryFollower
from app.ros2.messages import Duration, Header, JointTrajectory, JointTrajectoryPoint, String, Time
from app.ros2.participant import Participant
from app.ros2.qos import LATCHED
from tests.ros2.loopback import DOMAIN, NAMESPACE

GEN3 = get_robot("gen3")
NAMES = GEN3.joint_names
CONTINUOUS = np.array(GEN3.continuous)
HOME = np.array(GEN3.home)
START_TIMEOUT = 120.0  # s: a stand-in on a busy 2-core machine loads MuJoCo, numba and pinocchio first


def _point(q, tfs: float, velocities=()) -> JointTrajectoryPoint:
    return JointTrajectoryPoint(positions=list(q), velocities=list(velocities),
                                time_from_start=Duration.from_seconds(tfs))


def _msg(points, names=NAMES, stamp_ns: int = 0) -> JointTrajectory:
    return JointTrajectory(header=Header(stamp=Time.from_ns(stamp_ns)), joint_names=list(names), points=points)


# -- the controller's rules -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("msg", "reason"), [
    (_msg([]), "Empty trajectory received."),
    (_msg([_point(HOME, 0.01)], names=NAMES[:6]), "Joints on incoming trajectory don't match the controller joints."),
    (_msg([_point(HOME, 0.01)], names=(*NAMES[:6], "elbow")), "Incoming joint elbow doesn't match"),
    (_msg([_point(HOME, 0.01)], names=(*NAMES[:6], "joint_1")), "Joints on incoming trajectory don't match"),
    (_msg([_point(HOME, 0.01, velocities=[0.1] * 7)]), "Velocity of last trajectory point is not zero."),
    (_msg([_point(HOME, 0.02), _point(HOME, 0.01)]), "not strictly increasing"),
    (_msg([_point(HOME[:6], 0.01)]), "Mismatch between joint_names size (7) and positions (6)"),
    (_msg([_point(HOME, 0.01)], stamp_ns=1_000_000_000), "ends in the past"),
])
def test_the_follower_refuses_what_the_trajectory_controller_refuses(msg, reason):
    f = TrajectoryFollower(NAMES, CONTINUOUS)
    got = f.accept(msg, now=10.0, now_wall_ns=2_000_000_000_000_000_000, current=HOME)
    assert got is not None and reason in got
    assert f.sample(10.5) is None  # nothing accepted: the arm keeps what it has


def test_the_follower_moves_linearly_from_the_current_state_and_a_new_message_replaces_the_old():
    f = TrajectoryFollower(NAMES, CONTINUOUS)
    target = HOME + np.array([0.0, 0.1, 0.0, -0.2, 0.0, 0.0, 0.0])
    assert f.accept(_msg([_point(target, 0.004)]), now=1.0, now_wall_ns=0, current=HOME) is None
    np.testing.assert_allclose(f.sample(1.0), HOME)
    np.testing.assert_allclose(f.sample(1.001), HOME + 0.25 * (target - HOME))
    np.testing.assert_allclose(f.sample(1.004), target)
    np.testing.assert_allclose(f.sample(2.0), target)  # after the last point: held there
    measured = HOME + 0.5 * (target - HOME)  # the arm lags; the next message starts from where it is
    nxt = target + 0.01
    f.accept(_msg([_point(nxt, 0.004)]), now=1.002, now_wall_ns=0, current=measured)
    np.testing.assert_allclose(f.sample(1.002), measured, atol=1e-12)
    np.testing.assert_allclose(f.sample(1.004), measured + 0.5 * (nxt - measured), atol=1e-12)


def test_the_follower_maps_joints_by_name_and_goes_the_short_way_round_a_continuous_joint():
    f = TrajectoryFollower(NAMES, CONTINUOUS)
    current = HOME.copy()
    current[2] = 3.1  # joint_3 just below pi; the point is just past -pi: 0.16 rad away, not 6.1
    target = HOME.copy()
    target[2] = -3.1
    order = list(reversed(range(7)))
    f.accept(_msg([_point(target[order], 0.01)], names=[NAMES[i] for i in order]), now=0.0, now_wall_ns=0,
             current=current)
    mid = f.sample(0.005)
    assert mid[2] == pytest.approx(math.pi, abs=1e-9) or mid[2] == pytest.approx(-math.pi, abs=1e-9)
    path = np.array([f.sample(t)[2] for t in np.linspace(0, 0.01, 11)])
    assert np.all(np.abs(np.diff(path)) < 0.02)


# -- over DDS, two processes ------------------------------------------------------------------------------------
class StandIn:
    """`embody robot ros2` in a process of its own, on this session's loopback domain and namespace."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.receipts = tmp / f"receipts-{time.monotonic_ns()}.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "robot", "ros2", "--ros2-namespace", NAMESPACE,
             "--update-rate-hz", "500", "--state-rate-hz", "250", "--control-rate-hz", "500",
             "--receipts", str(self.receipts), *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        first = self.lines.get(timeout=START_TIMEOUT)
        assert first.startswith("stand-in Gen3"), first
        assert f"domain {DOMAIN}" in first and f"{NAMESPACE}/joint_states at 250 Hz" in first

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def stop(self) -> dict:
        """SIGINT, as Ctrl-C: it stops and writes what it received."""
        self.proc.send_signal(signal.SIGINT)
        assert self.proc.wait(timeout=60) == 0
        return json.loads(self.receipts.read_text())

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=60)


def _connected(**config) -> Ros2Arm:
    arm = Ros2Arm(GEN3, config=Ros2ArmConfig(namespace=NAMESPACE, **config))
    arm.connect()
    assert arm.wait_ready(START_TIMEOUT), "the stand-in's /joint_states never came"
    return arm


def _ticks(arm: Ros2Arm, targets, rate_hz: float = 250.0) -> list[np.ndarray]:
    """The servo loop's calls at a fixed rate: events, send (when ready), state; returns the measured q."""
    period, t0, measured = 1.0 / rate_hz, time.monotonic(), []
    for k, target in enumerate(targets):
        delay = t0 + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        arm.take_events() if k == 0 else None
        if arm.ready():
            arm.send_target(target)
        measured.append(arm.read_state().q)
    return measured


def test_the_driver_drives_the_stand_in_through_pi_every_command_arrives_and_the_estop_holds(tmp_path):
    stand_in = StandIn(tmp_path, "--physics", "kinematic")
    try:
        arm = _connected(stale_timeout=0.5)  # a busy shared machine: the exact timeout is the unit tests'
        assert [e.kind for e in arm.take_events()] == [LINK_UP]
        q0 = arm.read_state().q
        np.testing.assert_allclose(np.cos(q0), np.cos(HOME), atol=1e-6)  # at home, joint_3 read at +-pi
        # joint_3 and joint_5 half a radian each way, joint_3 through +-pi, at the filter's kind of pace
        steps = np.linspace(0.0, 1.0, 500)[:, None]
        path = q0 + steps * np.array([0.0, 0.2, 0.5 * np.sign(q0[2]), 0.0, -0.5, 0.0, 0.0])
        measured = np.array(_ticks(arm, np.vstack([path, np.repeat(path[-1:], 150, axis=0)])))
        np.testing.assert_allclose(measured[-1], path[-1], atol=0.01)  # it got there
        assert abs(measured[-1][2]) > math.pi + 0.4  # past pi, read unwrapped
        assert np.abs(np.diff(measured, axis=0)).max() < 0.05  # and never a 2 pi jump
        assert {e.kind for e in arm.take_events()} <= {LINK_UP}  # nothing stale, nothing latched
        held = arm.hold()
        _ticks(arm, [held + 0.3] * 100)  # the loop keeps ticking: nothing more is sent
        np.testing.assert_allclose(arm.read_state().q, held, atol=0.01)
        sent = arm.link_status()["commands_sent"]
        assert sent == 651  # 650 ticks and the hold
        arm.disconnect()
        summary = stand_in.stop()
    finally:
        if stand_in.proc.poll() is None:
            stand_in.kill()
    assert summary["received"] == sent  # none lost
    assert summary["refused"] == {}
    assert len(summary["receipts"]) == sent


def test_the_stand_in_latches_the_urdf_on_robot_description(tmp_path):
    stand_in = StandIn(tmp_path, "--physics", "kinematic")
    try:
        with Participant(DOMAIN, namespace=NAMESPACE) as late:  # joins after it was published
            r = late.reader("robot_description", String, LATCHED)
            end = time.monotonic() + 30
            got = []
            while not got and time.monotonic() < end:
                got = r.take()
                time.sleep(0.01)
        assert got and got[0][0].data == GEN3.urdf_path.read_text()
    finally:
        stand_in.kill()


def test_a_stand_in_that_vanishes_is_stale_and_after_its_restart_the_driver_waits_for_a_reset(tmp_path):
    stand_in = StandIn(tmp_path)  # MuJoCo, the default physics
    try:
        arm = _connected(stale_timeout=0.3)
        arm.take_events()
        _ticks(arm, [arm.read_state().q] * 50)
        stand_in.kill()  # the robot's PC goes away without a word
        measured_before = arm.read_state().q
        t_kill = time.monotonic()
        events = []
        while STALE not in [e.kind for e in events]:
            assert time.monotonic() - t_kill < 5.0
            events += arm.take_events()
            arm.send_target(measured_before)
            time.sleep(0.004)
        assert [e for e in events if e.kind == STALE][0].latch
        assert not arm.ready()
        sent = arm.link_status()["commands_sent"]
        stand_in = StandIn(tmp_path)  # it comes back
        end = time.monotonic() + START_TIMEOUT
        while STATE_BACK not in [e.kind for e in events]:
            assert time.monotonic() < end
            events += arm.take_events()
            time.sleep(0.004)
        for _ in range(100):  # the loop keeps ticking: the link is fresh but latched
            assert not arm.ready()
            arm.send_target(arm.read_state().q)
            time.sleep(0.004)
        assert arm.link_status()["commands_sent"] == sent
        arm.clear()  # the operator's reset
        assert arm.ready()
        _ticks(arm, [arm.read_state().q] * 25)
        assert arm.link_status()["commands_sent"] == sent + 25
        arm.disconnect()
        assert stand_in.stop()["received"] == 25
    finally:
        if stand_in.proc.poll() is None:
            stand_in.kill()


def test_stand_in_mistakes_are_one_line_and_exit_2():
    out = subprocess.run([sys.executable, "-m", "app.cli", "robot", "ros2", "--physics", "kinematic",
                          "--ros2-namespace", "/arm__1", "--duration", "1"], capture_output=True, text=True,
                         timeout=START_TIMEOUT)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "'__'" in out.stderr
    for args, fragment in ((["--state-rate-hz", "5000"], "outside 100-1000 Hz"),
                           (["--ros2-domain-id", "300"], "--ros2-domain-id: Input should be less than or equal to 232")):
        out = subprocess.run([sys.executable, "-m", "app.cli", "robot", "ros2", *args], capture_output=True,
                             text=True, timeout=START_TIMEOUT)
        assert out.returncode == 2 and out.stderr.strip().count("\n") == 0 and fragment in out.stderr
