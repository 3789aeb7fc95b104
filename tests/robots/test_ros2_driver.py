"""`Ros2Arm`'s link safety, each guarantee a test, on a scripted link and clock (no DDS: exact timing).

The messages it writes are the real ones; the link only records them and hands over the JointStates a test
publishes. The same driver on real DDS against the stand-in robot is in test_ros2_standin.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.config import Settings
from app.core.errors import DeviceNotConnectedError
from app.robots.description import get_robot
from app.robots.factory import make_driver
from app.robots.ros2_driver import (
    BAD_STATE,
    FOLLOWING_ERROR,
    LINK_UP,
    STALE,
    STATE_BACK,
    LinkNotReadyError,
    Ros2Arm,
)
from app.robots.ros2_joints import wrap_pi
from app.robots.ros2_link import Ros2ArmConfig
from app.ros2.messages import Header, JointState, JointTrajectory, Time
from app.ros2.names import Ros2NameError

GEN3 = get_robot("gen3")
NAMES = list(GEN3.joint_names)
CONTINUOUS = np.array(GEN3.continuous)
HOME = np.array(GEN3.home)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class ScriptedLink:
    """A `Ros2Link` whose JointStates the test publishes and whose trajectories it reads."""

    state_topic = "/joint_states"
    command_topic = "/joint_trajectory_controller/joint_trajectory"

    def __init__(self, config: Ros2ArmConfig) -> None:
        self.config = config
        self.pending: list[JointState] = []
        self.sent: list[JointTrajectory] = []
        self.closed = False

    def take_state(self) -> JointState | None:
        newest = self.pending[-1] if self.pending else None
        self.pending.clear()
        return newest

    def send(self, msg: JointTrajectory) -> None:
        self.sent.append(msg)

    def peers(self) -> dict[str, int]:
        return {"state_publishers": 1, "command_subscribers": 1}

    def close(self) -> None:
        self.closed = True

    def publish(self, q, *, names=None, prefix="", wrap=True, velocity=None, effort=()) -> None:
        """A JointState of `q` (description order) under `names` (default: the arm's, with `prefix`), the
        continuous joints wrapped as Kortex reports them; a name not the arm's (a gripper) reads 0.5."""
        q = np.array(q, dtype=float)
        if wrap:
            q[CONTINUOUS] = wrap_pi(q[CONTINUOUS])
        by_name = {prefix + n: float(v) for n, v in zip(NAMES, q, strict=True)}
        msg_names = list(by_name) if names is None else list(names)
        self.pending.append(JointState(
            header=Header(stamp=Time.from_ns(1_000_000)), name=msg_names,
            position=[by_name.get(n, 0.5) for n in msg_names],
            velocity=[] if velocity is None else list(velocity), effort=list(effort)))

    def points(self) -> list[np.ndarray]:
        return [np.array(m.points[0].positions) for m in self.sent]


def _arm(**config) -> tuple[Ros2Arm, ScriptedLink, Clock]:
    clock = Clock()
    links: list[ScriptedLink] = []

    def factory(c: Ros2ArmConfig) -> ScriptedLink:
        links.append(ScriptedLink(c))
        return links[-1]

    arm = Ros2Arm(GEN3, config=Ros2ArmConfig(**config), link_factory=factory, clock=clock)
    arm.connect()
    arm.take_events()  # the servo loop's first tick: what arrives from now on has a known age
    return arm, links[0], clock


def _kinds(arm: Ros2Arm) -> list[tuple[str, bool]]:
    return [(e.kind, e.latch) for e in arm.take_events()]


def test_nothing_is_sent_before_the_first_joint_states():
    arm, link, clock = _arm()
    assert arm.is_connected and not arm.ready()
    for call in (lambda: arm.send_target(HOME), arm.read_state, arm.hold):
        with pytest.raises(LinkNotReadyError, match="no /joint_states yet"):
            call()
    clock.t += 5.0
    assert not arm.ready() and link.sent == []
    link.publish(HOME)
    assert arm.ready()
    assert _kinds(arm) == [(LINK_UP, False)]
    assert link.sent == []  # being ready sends nothing either


def test_the_soft_start_begins_at_the_measured_pose():
    arm, link, clock = _arm()
    measured = HOME + np.array([0.1, -0.05, 0.2, 0.03, -0.4, 0.02, 0.3])
    link.publish(measured, velocity=[0.01] * 7, effort=[1.5] * 7)
    state = arm.read_state()
    np.testing.assert_allclose(state.q, wrap_pi(measured) * CONTINUOUS + measured * ~CONTINUOUS, atol=1e-12)
    np.testing.assert_allclose(state.q_target, state.q)  # nothing commanded yet: the target is where it is
    np.testing.assert_allclose(state.dq, 0.01)
    np.testing.assert_allclose(state.tau, 1.5)
    assert state.t == clock.t
    # the first command the loop sends from there is sent as given
    np.testing.assert_allclose(arm.send_target(state.q), state.q)
    np.testing.assert_allclose(link.points()[0], state.q)


def test_joints_are_found_by_name_never_by_order():
    arm, link, _ = _arm()
    q = HOME + np.arange(7) * 0.01
    shuffled = ["robotiq_85_left_knuckle_joint", *reversed(NAMES)]
    link.publish(q, names=shuffled)
    got = arm.read_state().q
    expected = q.copy()
    expected[CONTINUOUS] = wrap_pi(q[CONTINUOUS])
    np.testing.assert_allclose(got, expected)
    arm.take_events()
    link.publish(q, names=NAMES[:6])  # joint_7 missing: ignored, said once
    link.publish(q, names=NAMES[:6])
    arm.read_state()
    link.publish(q, names=NAMES[:6])
    arm.read_state()
    events = arm.take_events()
    assert [(e.kind, e.latch) for e in events] == [(BAD_STATE, False)]
    assert "joint_7 missing" in events[0].detail


def test_each_command_is_one_point_with_the_joint_names_and_a_time_from_start_of_the_setting():
    arm, link, _ = _arm(time_from_start_ticks=1.5, joint_prefix="left_")
    arm.servo_rate_hz = 250.0
    link.publish(HOME, prefix="left_")
    target = HOME + 0.01
    arm.send_target(target)
    (msg,) = link.sent
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 0)  # "start now"
    assert msg.joint_names == [f"left_{n}" for n in NAMES]
    (point,) = msg.points
    np.testing.assert_allclose(point.positions, target)
    assert point.velocities == [] and point.accelerations == [] and point.effort == []
    assert (point.time_from_start.sec, point.time_from_start.nanosec) == (0, 6_000_000)  # 1.5 ticks at 250 Hz


def test_a_stale_state_stops_sending_latches_and_only_a_reset_with_fresh_state_resumes():
    arm, link, clock = _arm()
    link.publish(HOME)
    arm.take_events()
    arm.send_target(HOME + 0.001)
    clock.t += 0.1  # exactly the timeout: still fresh
    assert arm.ready()
    arm.send_target(HOME + 0.002)
    assert len(link.sent) == 2
    clock.t += 0.0001  # now older than 100 ms
    commanded = arm.send_target(HOME + 0.003)
    np.testing.assert_allclose(commanded, HOME + 0.002)  # what the arm was last told; nothing new sent
    assert len(link.sent) == 2
    (stale,) = arm.take_events()
    assert (stale.kind, stale.latch) == (STALE, True)
    assert "no /joint_states for 100 ms" in stale.detail
    link.publish(HOME + 0.002)  # the peer is back: still latched
    assert not arm.ready()
    arm.send_target(HOME + 0.003)
    assert len(link.sent) == 2
    assert _kinds(arm) == [(STATE_BACK, False)]
    arm.clear()
    assert arm.ready()
    arm.send_target(HOME + 0.003)
    assert len(link.sent) == 3


def test_a_reset_while_the_state_is_still_stale_is_refused():
    arm, link, clock = _arm()
    link.publish(HOME)
    clock.t += 0.5
    assert not arm.ready()
    arm.take_events()
    arm.clear()
    assert not arm.ready()
    (refused,) = arm.take_events()
    assert (refused.kind, refused.latch) == (STALE, True) and "reset refused" in refused.detail
    link.publish(HOME)
    assert not arm.ready()  # fresh again, but the fault is latched until the next reset
    arm.clear()
    assert arm.ready()


def test_a_vanished_peer_is_stale_and_when_it_comes_back_the_driver_waits_for_a_reset():
    arm, link, clock = _arm()
    link.publish(HOME)
    for _ in range(10):  # streaming at 500 Hz
        clock.t += 0.002
        link.publish(HOME)
        arm.send_target(HOME)
    last_state = clock.t
    sent = len(link.sent)
    for _ in range(100):  # the robot's PC reboots: 2 s of ticks with no state
        clock.t += 0.02
        arm.take_events()
        arm.send_target(HOME)
        if clock.t - last_state <= 0.1 - 0.002:  # within the timeout (with the tick of doubt): still sending
            sent += 1
        assert len(link.sent) == sent
    link.publish(HOME + 0.05)  # it is back, the arm moved while it was away
    for _ in range(50):
        clock.t += 0.002
        link.publish(HOME + 0.05)
        arm.send_target(HOME + 0.05)
        assert not arm.ready()
    assert len(link.sent) == sent
    arm.clear()
    assert arm.ready()
    np.testing.assert_allclose(arm.read_state().q, HOME + 0.05)  # the soft start's pose after the reset


def test_a_following_error_past_its_bound_holds_where_measured_and_latches():
    arm, link, _ = _arm(following_error=(0.2, 0.1, 0.2, 0.2, 0.2, 0.2, 0.2))
    measured = HOME.copy()
    link.publish(measured)
    arm.take_events()
    arm.send_target(HOME + 0.05)
    held = arm.send_target(HOME + np.array([0, 0.11, 0, 0, 0, 0, 0]))  # joint_2: 0.11 rad > 0.1
    np.testing.assert_allclose(held, measured)
    np.testing.assert_allclose(link.points()[-1], measured)  # one point where it is measured
    assert len(link.sent) == 2
    (event,) = arm.take_events()
    assert (event.kind, event.latch) == (FOLLOWING_ERROR, True)
    assert event.detail.startswith("joint_2: the command is 0.110 rad from the measured position (bound 0.100")
    assert event.extra["joint"] == "joint_2"
    assert arm.link_status()["holding"] and not arm.ready()
    arm.send_target(measured)
    assert len(link.sent) == 2  # nothing more until the reset
    arm.clear()
    arm.send_target(measured + 0.01)
    assert len(link.sent) == 3


def test_the_estop_holds_the_arm_where_measured_with_one_point_and_then_sends_nothing():
    arm, link, clock = _arm()
    link.publish(HOME)
    for k in range(5):
        arm.send_target(HOME + 0.01 * k)
    measured = HOME + 0.03  # the arm lags the commands
    link.publish(measured)
    held = arm.hold()
    np.testing.assert_allclose(held, measured)
    last = link.sent[-1]
    assert len(last.points) == 1  # never an empty trajectory: the controller drops those and keeps going
    np.testing.assert_allclose(last.points[0].positions, measured)
    n = len(link.sent)
    np.testing.assert_allclose(arm.hold(), measured)  # a second e-stop sends nothing new
    np.testing.assert_allclose(arm.send_target(HOME + 0.1), measured)
    clock.t += 0.01
    link.publish(measured)
    assert len(link.sent) == n and not arm.ready()
    arm.clear()
    assert arm.ready()
    arm.send_target(measured)
    assert len(link.sent) == n + 1


def test_the_estop_on_a_stale_link_sends_nothing():
    arm, link, clock = _arm()
    link.publish(HOME)
    arm.send_target(HOME + 0.01)
    clock.t += 0.2
    np.testing.assert_allclose(arm.hold(), HOME + 0.01)  # held where it was last told to go
    assert len(link.sent) == 1


def test_a_continuous_joint_through_pi_reads_and_is_commanded_without_a_2pi_jump():
    arm, link, clock = _arm()
    start = HOME.copy()  # joint_3 at 180 deg: Kortex reports it at +-pi
    link.publish(start)
    q = arm.read_state().q.copy()
    true = q.copy()
    for _ in range(400):  # joint_3 (and joint_7) turning steadily through +-pi
        clock.t += 0.002
        q[2] += 0.0015
        q[6] -= 0.004
        arm.send_target(q)
        true = true + (q - true) * 0.5  # the arm follows
        link.publish(true)  # published wrapped to (-pi, pi]
        state = arm.read_state()
        np.testing.assert_allclose(state.q, true, atol=1e-9)
    assert q[2] > math.pi + 0.5 and q[6] < math.pi / 2 - 1.5
    steps = np.abs(np.diff(np.array(link.points()), axis=0))
    assert steps.max() < 0.005  # no command ever jumps


def test_link_status_reports_what_the_health_route_shows():
    arm, link, clock = _arm(namespace="/arm1")
    status = arm.link_status()
    assert status["connected"] is False and status["state_age_ms"] is None and status["ready"] is False
    link.publish(HOME)
    arm.send_target(HOME + np.array([0, 0, 0, 0.02, 0, 0, 0]))
    clock.t += 0.004
    status = arm.link_status()
    assert status["state_topic"] == "/arm1/joint_states"
    assert status["command_topic"] == "/arm1/joint_trajectory_controller/joint_trajectory"
    assert status["connected"] and status["ready"] and not status["stale"] and not status["holding"]
    assert status["fault"] is None
    assert status["state_age_ms"] == pytest.approx(4.0)
    assert status["states_received"] == 1 and status["commands_sent"] == 1
    assert status["following_error_rad"] == pytest.approx(0.02) and status["following_error_joint"] == "joint_4"
    assert status["following_error_bound_rad"] == [0.5] * 7
    assert status["peers"] == {"state_publishers": 1, "command_subscribers": 1}
    clock.t += 0.2
    status = arm.link_status()
    assert status["stale"] and not status["connected"] and "went stale" in status["fault"]


def test_disconnect_closes_the_link_and_the_driver_is_then_not_connected():
    arm, link, _ = _arm()
    link.publish(HOME)
    arm.disconnect()
    assert link.closed and not arm.is_connected and not arm.ready()
    with pytest.raises(DeviceNotConnectedError):
        arm.read_state()
    arm.disconnect()  # twice is fine


def test_bad_targets_are_refused_and_targets_are_clipped_to_the_hard_limits():
    arm, link, _ = _arm(following_error=(10.0,))
    link.publish(HOME)
    with pytest.raises(ValueError, match="shape"):
        arm.send_target(np.zeros(6))
    with pytest.raises(ValueError, match="non-finite"):
        arm.send_target(np.full(7, np.nan))
    q = HOME.copy()
    q[1] = 9.0
    assert arm.send_target(q)[1] == GEN3.upper[1]


def test_the_factory_builds_it_from_the_settings_and_refuses_bad_ones():
    arm = make_driver("ros2", settings=Settings(ros2_namespace="/arm1", ros2_following_error="0.1",
                                                ros2_time_from_start_ticks=1.0, ros2_domain_id=7))
    assert isinstance(arm, Ros2Arm) and not arm.is_connected  # nothing joins the graph before connect()
    assert arm.config.namespace == "/arm1" and arm.config.following_error == (0.1,) and arm.config.domain_id == 7
    assert arm.servo_rate_hz == 500.0
    with pytest.raises(ValueError, match="1 or 7 bounds"):
        make_driver("ros2", settings=Settings(ros2_following_error="0.1,0.2"))
    with pytest.raises(Ros2NameError, match="'__'"):
        make_driver("ros2", settings=Settings(ros2_state_topic="joint__states"))
    with pytest.raises(ValueError, match="positive number"):
        Settings(ros2_following_error="0.1,-0.2,0.1,0.1,0.1,0.1,0.1")


# -- the guarantees as properties over any sequence of what can happen -------------------------------------------
_ACTIONS = st.lists(st.one_of(
    st.tuples(st.just("state"), st.floats(0.0, 0.06), st.floats(-0.3, 0.3)),  # a state after dt, offset
    st.tuples(st.just("tick"), st.floats(0.0, 0.06), st.floats(-0.3, 0.3)),  # the loop sends after dt, offset
    st.tuples(st.just("hold"), st.just(0.0), st.just(0.0)),
    st.tuples(st.just("clear"), st.just(0.0), st.just(0.0)),
), max_size=60)


@settings(max_examples=300, deadline=None)
@given(actions=_ACTIONS)
def test_whatever_happens_nothing_is_sent_unless_the_state_is_fresh_unlatched_and_near(actions):
    """Each command sent: after a first state, the newest state at most the stale timeout old (counted from the
    call before the one that took it), no latch (stale, following error, e-stop) since the last reset that
    could lift it, and within the following-error bound of that state -- or it is the e-stop's hold point at
    the measured position."""
    arm, link, clock = _arm(following_error=(0.2,))
    measured = None  # the newest published state (description order, unwrapped)
    received_at = None  # the model's bound on its arrival: the driver's call before the one that took it
    last_call = clock.t
    latched = False  # the driver must refuse to send until a clear() with a fresh state
    for kind, dt, offset in actions:
        clock.t += dt
        if received_at is not None and clock.t - received_at > 0.1:
            latched = True  # stale by now
        age_ok = received_at is not None and clock.t - received_at <= 0.1
        before = len(link.sent)
        if kind == "state":
            measured = HOME + offset
            link.publish(measured, wrap=False)  # unwrapping has its own test: here the bounds are the point
            arm.take_events()
            received_at = last_call
        elif kind == "tick":
            if measured is None:
                with pytest.raises(LinkNotReadyError):
                    arm.send_target(HOME)
                last_call = clock.t
                continue
            target = measured + offset
            arm.send_target(target)
            if len(link.sent) > before:
                assert not latched and age_ok
                point = link.points()[-1]
                if np.abs(offset) <= 0.2:
                    np.testing.assert_allclose(point, np.clip(target, GEN3.lower, GEN3.upper), atol=1e-9)
                else:  # past the bound: the one point sent is the hold at the measured position
                    np.testing.assert_allclose(point, measured, atol=1e-9)
                    latched = True
            else:
                assert latched or not age_ok
        elif kind == "hold":
            if measured is None:
                with pytest.raises(LinkNotReadyError):
                    arm.hold()
                last_call = clock.t
                continue
            arm.hold()
            if len(link.sent) > before:
                assert not latched and age_ok
                np.testing.assert_allclose(link.points()[-1], measured, atol=1e-9)
            latched = True
        elif kind == "clear":
            arm.clear()
            if age_ok:
                latched = False
        last_call = clock.t
        assert len(link.sent) - before <= 1
        fresh = received_at is not None and clock.t - received_at <= 0.1
        assert arm.ready() == (measured is not None and fresh and not latched)


def test_wait_ready_calls_the_link_until_a_state_of_known_age_is_there():
    arm, link, _ = _arm()
    assert not arm.wait_ready(0.02)
    link.publish(HOME)
    assert arm.wait_ready(1.0)
