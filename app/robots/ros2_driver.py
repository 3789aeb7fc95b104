"""`Ros2Arm`: an arm behind a ROS 2 trajectory controller (Kinova's ros2_kortex), over DDS with no ROS installed.

What goes over the wire (ros2_kortex's defaults; every name a setting, `Ros2ArmConfig`):
- each `send_target` is one `trajectory_msgs/JointTrajectory` on `/joint_trajectory_controller/joint_trajectory`:
  the arm's joint names, one point with the positions and a `time_from_start` of one to two ticks of the servo
  loop, and a zero stamp ("start now"). ros2_controllers' joint_trajectory_controller takes a new message
  on its topic as a new trajectory that replaces the old and interpolates from the measured state to the point;
- `sensor_msgs/JointState` from `/joint_states` is the measured state. Joints are found by name in each
  message, never by order, and the continuous joints, which Kortex reports wrapped to (-pi, pi], are unwrapped
  against the last command (`app.robots.ros2_joints`): the commands stay continuous, no 2 pi jump is sent.

The link's safety, each latched until the operator's reset (`clear`) and said in an event (`take_events`):
- nothing is sent before the first `/joint_states` (`ready()` is False until one of known age has arrived;
  `read_state` raises `LinkNotReadyError` until any has), so the servo loop's soft start begins at the measured
  pose;
- a state older than the stale timeout (100 ms) stops every command and emits `driver_stale` (latch): the
  controller then holds the last point it got, at most two ticks of motion ahead. A peer that vanishes (the
  robot's PC rebooted) goes stale the same way; when its states come back (`driver_state_back`) nothing is sent
  until a reset, and a reset while the state is still stale is refused (`driver_stale` again);
- a command farther than the following-error bound from the measured position (per joint) is not sent: the
  arm is held where it is measured and `driver_following_error` (latch) names the joint;
- the e-stop (`hold`) sends one point at the measured position. The controller's topic refuses an empty
  trajectory (ros2_controllers logs "Empty trajectory received." and keeps the old one, so it would not stop the
  arm); a single point is a trajectory it accepts and runs. Nothing more is sent until `clear`.

The driver does its work when called: each call takes the newest `/joint_states` from the DDS reader (which
keeps the latest). A message taken at one call arrived after the call before it, so that earlier call's time
is the message's age bound: the driver must be called at least once per stale timeout (the servo loop calls
it every tick), a gap longer than that between two calls counts as stale, and a message taken at the first
call after `connect` (of unknown age) is not enough to be ready. A message whose writer is gone is not taken.
Thread-safe: one lock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from app.core.errors import DeviceNotConnectedError
from app.robots.description import RobotDescription, get_robot
from app.robots.driver import DriverEvent, RobotDriver, RobotState
from app.robots.fast_kinematics import ToolPoseKernel
from app.robots.kinematics import Kinematics
from app.robots.ros2_joints import BadJointState, JointMap, unwrap
from app.robots.ros2_link import DdsLink, Ros2ArmConfig, Ros2Link
from app.robots.simulated import tool_pose
from app.ros2 import names
from app.ros2.messages import Duration, Header, JointState, JointTrajectory, JointTrajectoryPoint
from app.ros2.participant import Ros2Error, domain_id

#: The events this driver emits (`DriverEvent.kind`).
LINK_UP: Final = "driver_link_up"  # the first /joint_states: ready
STALE: Final = "driver_stale"  # latch: no fresh state, nothing sent until a reset
STATE_BACK: Final = "driver_state_back"  # states again after a stale spell (still latched)
FOLLOWING_ERROR: Final = "driver_following_error"  # latch: the arm is not where it was told to be
LINK_ERROR: Final = "driver_link_error"  # latch: DDS refused a write
BAD_STATE: Final = "driver_bad_state"  # a JointState the arm cannot use was ignored
EVENT_KINDS: Final = (LINK_UP, STALE, STATE_BACK, FOLLOWING_ERROR, LINK_ERROR, BAD_STATE)


class LinkNotReadyError(DeviceNotConnectedError):
    """No `/joint_states` has arrived yet: the arm's state is unknown, so nothing can be read, sent or held."""


@dataclass(frozen=True)
class _Measured:
    q: np.ndarray  # (dof,) rad, unwrapped
    dq: np.ndarray  # (dof,) rad/s
    tau: np.ndarray | None  # (dof,) N m
    taken: float  # s, the driver's monotonic clock when it took the message
    received: float | None  # s, it arrived after this: the call before the one that took it (None: unknown)
    stamp_ns: int  # the message's header stamp (the publisher's clock)
    taken_ns: int  # wall clock when it was taken


class Ros2Arm(RobotDriver):
    """The arm behind ros2_kortex's joint_trajectory_controller (module docstring: what it sends and guards)."""

    #: The trajectory controller interpolates between points at ros2_control's 1 kHz, so the stream need not
    #: match it; 500 Hz is the rate Kinova's own MoveIt Servo configuration (kortex_bringup's servo.yaml,
    #: publish_period 0.002) streams JointTrajectory points at, two controller updates per point.
    servo_rate_hz = 500.0

    def __init__(
        self,
        description: RobotDescription | None = None,
        *,
        config: Ros2ArmConfig | None = None,
        servo_rate_hz: float | None = None,
        link_factory: Callable[[Ros2ArmConfig], Ros2Link] = DdsLink,
        clock: Callable[[], float] = time.monotonic,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.description = description if description is not None else get_robot("gen3")
        self.config = config if config is not None else Ros2ArmConfig()
        if servo_rate_hz is not None:
            if not (math.isfinite(servo_rate_hz) and servo_rate_hz > 0):
                raise ValueError(f"servo_rate_hz must be a positive number, got {servo_rate_hz}")
            self.servo_rate_hz = float(servo_rate_hz)
        c = self.config
        dof = self.description.dof
        if len(c.following_error) not in (1, dof):
            raise ValueError(f"following_error needs 1 or {dof} bounds for {self.description.name}, got "
                             f"{len(c.following_error)}")
        if not 1.0 <= c.time_from_start_ticks <= 2.0:
            raise ValueError(f"time_from_start_ticks must be 1 to 2, got {c.time_from_start_ticks}")
        # names are checked here, so a typo in a topic is a clear error before anything joins the graph
        names.fully_qualified(c.state_topic, c.namespace)
        names.fully_qualified(c.command_topic, c.namespace)
        self._bound = np.broadcast_to(np.asarray(c.following_error, dtype=float), (dof,)).copy()
        self._joints = JointMap(tuple(c.joint_prefix + n for n in self.description.joint_names))
        self._continuous = np.array(self.description.continuous or (False,) * dof, dtype=bool)
        self._lower, self._upper = self.description.limits()
        self._pose_into = ToolPoseKernel(Kinematics(self.description)).pose_into
        self._link_factory = link_factory
        self._clock = clock
        self._wall_ns = wall_ns
        self._lock = threading.RLock()
        self._link: Ros2Link | None = None
        self._reset_link_state()

    def _reset_link_state(self) -> None:
        self._state: _Measured | None = None
        self._last_call: float | None = None  # the driver's clock at the last call that took the state
        self._known = False  # a state of known age has arrived (LINK_UP said)
        self._last_sent: np.ndarray | None = None  # unwrapped, what the controller was last told
        self._held: np.ndarray | None = None  # while holding: the held position
        self._stale = False  # the stale fault, latched
        self._back_reported = False
        self._fault: tuple[str, str] | None = None  # another latched fault: (kind, detail)
        self._bad_reason: str | None = None
        self._events: list[DriverEvent] = []
        self._states = 0
        self._sent = 0
        self._following = 0.0
        self._following_joint: str | None = None
        self._following_max = 0.0

    # -- RobotDriver ----------------------------------------------------------------------------------------------
    def connect(self) -> None:
        """Join the ROS 2 graph (the reader and the writer); connecting twice is a no-op. Nothing is sent."""
        with self._lock:
            if self._link is None:
                self._reset_link_state()
                self._link = self._link_factory(self.config)

    def disconnect(self) -> None:
        """Leave the graph (the controller keeps its last point); safe to call twice."""
        with self._lock:
            link, self._link = self._link, None
            if link is not None:
                link.close()

    @property
    def is_connected(self) -> bool:
        return self._link is not None

    def ready(self) -> bool:
        with self._lock:
            if self._link is None:
                return False
            now = self._poll()
            return self._can_send(now)

    def wait_ready(self, timeout_s: float, poll_s: float = 0.002) -> bool:
        """Call the link every `poll_s` until `ready()` or `timeout_s` has passed (for a caller without a servo
        loop of its own: a script, a test); whether it is ready."""
        end = time.monotonic() + timeout_s
        while not self.ready():
            if time.monotonic() >= end:
                return False
            time.sleep(poll_s)
        return True

    def read_state(self) -> RobotState:
        """The latest measured state (t: when the driver took it, its monotonic clock); the last one known while
        the link is stale. `LinkNotReadyError` before the first `/joint_states`."""
        with self._lock:
            self._poll()
            s = self._require_state()
            pose = np.empty(7)
            self._pose_into(s.q, pose)
            return RobotState(t=s.taken, q=s.q.copy(), dq=s.dq.copy(), q_target=self._commanded(s).copy(),
                              tool=tool_pose(pose.tolist()), tau=None if s.tau is None else s.tau.copy())

    def send_target(self, q: np.ndarray) -> np.ndarray:
        """Send `q` (rad, clipped to the hard limits) as one trajectory point; returns it. When the link may not
        send (stale, holding, a latched fault) nothing is sent and it returns what the arm was last commanded.

        A target of the wrong shape or with NaN/inf raises `ValueError`; before the first state,
        `LinkNotReadyError`."""
        target = np.asarray(q, dtype=np.float64)
        if target.shape != (self.description.dof,):
            raise ValueError(f"target must have shape ({self.description.dof},) for {self.description.name}, "
                             f"got {target.shape}")
        if not np.all(np.isfinite(target)):
            raise ValueError(f"target has non-finite values at joints {np.flatnonzero(~np.isfinite(target)).tolist()}")
        target = np.minimum(np.maximum(target, self._lower), self._upper)
        with self._lock:
            now = self._poll()
            s = self._require_state()
            if not self._can_send(now):
                return self._commanded(s).copy()
            error = np.abs(target - s.q)
            worst = int(np.argmax(error))
            self._following, self._following_joint = float(error[worst]), self._joints.names[worst]
            self._following_max = max(self._following_max, self._following)
            over = np.flatnonzero(error > self._bound)
            if over.size:
                j = int(over[np.argmax(error[over])])
                self._latch(FOLLOWING_ERROR, f"{self._joints.names[j]}: the command is {error[j]:.3f} rad from the "
                            f"measured position (bound {self._bound[j]:.3f} rad); holding where measured",
                            joint=self._joints.names[j], error_rad=float(error[j]), bound_rad=float(self._bound[j]))
                return self._hold_at_measured(s)
            if not self._send(target):
                return self._commanded(s).copy()
            return target.copy()

    def hold(self) -> np.ndarray:
        """The e-stop: one point at the measured position (nothing while stale); nothing more is sent until
        `clear()`. Returns the held position. `LinkNotReadyError` before the first state."""
        with self._lock:
            now = self._poll()
            s = self._require_state()
            if self._held is not None:
                return self._held.copy()
            if not self._fresh(s, now) or self._stale or self._fault is not None:
                self._held = self._commanded(s).copy()  # a stale or faulted link sends nothing
                return self._held.copy()
            return self._hold_at_measured(s)

    def clear(self) -> None:
        """The operator's reset: lifts the hold and the latched faults when the state is fresh, so sending may
        resume (the servo loop then soft-starts from `read_state().q`). While the state is still stale the stale
        fault stays latched and `driver_stale` says so."""
        with self._lock:
            now = self._poll()
            s = self._state
            if s is None:
                return
            if not self._fresh(s, now):
                age = "of unknown age" if s.received is None else f"{(now - s.received) * 1e3:.0f} ms old"
                self._event(STALE, f"reset refused: {self._topic('state')} is {age} (timeout "
                            f"{self.config.stale_timeout * 1e3:.0f} ms); reset again once the robot publishes",
                            latch=True)
                self._stale = True
                return
            self._stale = False
            self._fault = None
            self._held = None
            self._last_sent = None
            self._following = 0.0
            self._following_joint = None
            self._following_max = 0.0

    def take_events(self) -> list[DriverEvent]:
        with self._lock:
            if self._link is not None:
                self._poll()
            events, self._events = self._events, []
            return events

    def link_status(self) -> dict[str, Any]:
        """The link's health, JSON-ready (docs/real_arm.md explains each field)."""
        with self._lock:
            connected = self._link is not None
            now = self._poll() if connected else self._clock()
            s = self._state
            age = None if s is None or s.received is None else now - s.received
            detail = None
            if self._fault is not None:
                detail = self._fault[1]
            elif self._stale:
                detail = f"{self._topic('state')} went stale"
            return {
                "driver": "ros2",
                "domain_id": domain_id(self.config.domain_id),
                "state_topic": self._topic("state"),
                "command_topic": self._topic("command"),
                "connected": connected and age is not None and age <= self.config.stale_timeout,
                "ready": connected and self._can_send(now),
                "stale": self._stale,
                "holding": self._held is not None,
                "fault": detail,
                "state_age_ms": None if age is None else round(age * 1e3, 2),
                "stamp_delay_ms": None if s is None else round((s.taken_ns - s.stamp_ns) / 1e6, 2),
                "states_received": self._states,
                "commands_sent": self._sent,
                "following_error_rad": round(self._following, 5),
                "following_error_joint": self._following_joint,
                "following_error_max_rad": round(self._following_max, 5),
                "following_error_bound_rad": [float(b) for b in self._bound],
                "peers": self._link.peers() if self._link is not None else None,
            }

    def state_times(self) -> tuple[int, int, int] | None:
        """(the newest state's header stamp, the wall-clock time the driver took it (ns), states taken so far);
        None before the first. Their difference is the state's age when the servo loop got it (clocks alike)."""
        with self._lock:
            s = self._state
            return None if s is None else (s.stamp_ns, s.taken_ns, self._states)

    # -- internals (the lock held) --------------------------------------------------------------------------------
    def _poll(self) -> float:
        """Take the newest state, and latch stale when the last one is older than the timeout; returns now."""
        if self._link is None:
            raise DeviceNotConnectedError(f"Ros2Arm ({self.description.name}) is not connected; call connect() "
                                          "or use it as a context manager")
        now = self._clock()
        previous, self._last_call = self._last_call, now
        s = self._state
        if s is not None and s.received is not None and not self._stale and \
                now - s.received > self.config.stale_timeout:
            self._stale = True
            self._back_reported = False
            age = now - s.received
            self._event(STALE, f"no {self._topic('state')} for {age * 1e3:.0f} ms (timeout "
                        f"{self.config.stale_timeout * 1e3:.0f} ms): nothing more is sent until a reset",
                        latch=True, age_ms=round(age * 1e3, 1))
        msg = self._link.take_state()
        if msg is not None:
            self._take(msg, now, previous)
        return now

    def _take(self, msg: JointState, now: float, received: float | None) -> None:
        try:
            m = self._joints.pick(msg.name, msg.position, msg.velocity, msg.effort)
        except BadJointState as err:
            if str(err) != self._bad_reason:
                self._bad_reason = str(err)
                self._event(BAD_STATE, f"ignored: {err}")
            return
        self._bad_reason = None
        reference = self._last_sent if self._last_sent is not None else \
            (self._state.q if self._state is not None else None)
        q = m.position if reference is None else unwrap(m.position, reference, self._continuous)
        first = received is not None and not self._known
        self._known = self._known or received is not None
        self._state = _Measured(q=q, dq=m.velocity if m.velocity is not None else np.zeros_like(q), tau=m.effort,
                                taken=now, received=received, stamp_ns=msg.header.stamp.to_ns(),
                                taken_ns=self._wall_ns())
        self._states += 1
        if first:
            self._event(LINK_UP, f"first {self._topic('state')}: the arm's state is known")
        elif self._stale and not self._back_reported:
            self._back_reported = True
            self._event(STATE_BACK, f"{self._topic('state')} is publishing again; reset to resume")

    def _fresh(self, s: _Measured, now: float) -> bool:
        return s.received is not None and now - s.received <= self.config.stale_timeout

    def _can_send(self, now: float) -> bool:
        s = self._state
        return (s is not None and self._fresh(s, now) and not self._stale and self._fault is None
                and self._held is None)

    def _require_state(self) -> _Measured:
        if self._state is None:
            raise LinkNotReadyError(f"no {self._topic('state')} yet on ROS 2 domain "
                                    f"{domain_id(self.config.domain_id)}: is the robot's ROS 2 side running "
                                    "(docs/real_arm.md)?")
        return self._state

    def _commanded(self, s: _Measured) -> np.ndarray:
        """What the arm is now commanded to: the held position, else the last command, else where it is."""
        if self._held is not None:
            return self._held
        return self._last_sent if self._last_sent is not None else s.q

    def _hold_at_measured(self, s: _Measured) -> np.ndarray:
        q = s.q.copy()
        self._held = q
        self._send(q)
        return q.copy()

    def _send(self, q: np.ndarray) -> bool:
        """One single-point trajectory to `q`; False (a latched link fault) when DDS refuses it."""
        tfs = Duration.from_seconds(self.config.time_from_start_ticks / self.servo_rate_hz)
        msg = JointTrajectory(header=Header(), joint_names=list(self._joints.names),
                              points=[JointTrajectoryPoint(positions=q.tolist(), time_from_start=tfs)])
        try:
            self._link.send(msg)  # type: ignore[union-attr]  # _poll checked it
        except Ros2Error as err:
            self._latch(LINK_ERROR, f"sending failed: {err}")
            return False
        self._last_sent = q
        self._sent += 1
        return True

    def _latch(self, kind: str, detail: str, **extra: Any) -> None:
        if self._fault is None:
            self._fault = (kind, detail)
        self._event(kind, detail, latch=True, **extra)

    def _event(self, kind: str, detail: str, latch: bool = False, **extra: Any) -> None:
        if len(self._events) < 256:  # nobody takes them: keep the first ones
            self._events.append(DriverEvent(kind, detail, latch, extra))

    def _topic(self, which: str) -> str:
        c = self.config
        return names.fully_qualified(c.state_topic if which == "state" else c.command_topic, c.namespace)
