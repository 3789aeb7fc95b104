"""`embody robot ros2`: embody's simulated Gen3 as a ROS 2 robot on ros2_kortex's topics, for the tests and for
people without an arm.

It is what `gen3.launch.py` gives `Ros2Arm` to talk to, in one process with no ROS installed: a participant
that
- follows `trajectory_msgs/JointTrajectory` on `/joint_trajectory_controller/joint_trajectory` as ros2_controllers'
  joint_trajectory_controller does on its topic (`TrajectoryFollower`): it refuses what that controller refuses
  (an empty trajectory, names that are not exactly its joints, a non-zero end velocity, ...), moves from the
  current measured state to each point over its `time_from_start` by linear interpolation (positions only), a
  new message replacing the old, taking continuous joints the short way round (the controller's
  angle_wraparound, which Jazzy turns on for a URDF's continuous joints), and holds the last point;
- sends what it samples at `update_rate_hz` (ros2_control's 1 kHz) to the simulated arm, `MujocoGen3` (mass,
  servos, gravity: the state lags and sags as a real arm's) or `SimGen3` (kinematic), each continuous joint on
  the arm's own turn, as Kortex takes a command modulo 360 degrees;
- publishes `sensor_msgs/JointState` on `/joint_states` at `state_rate_hz` (100-1000 Hz; the broadcaster's
  default is every update), the continuous joints wrapped to (-pi, pi] as Kortex's hardware interface reports
  them, and the arm's URDF on `/robot_description` (latched), as robot_state_publisher does.

One thread: it waits on the command reader until the next update is due, so a command is taken the moment it
arrives; `receipts` (when asked for) keeps each one's writer timestamp and arrival time, for the benchmark.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from pydantic import ValidationError

from app.core.config import Settings
from app.core.settings_args import overrides, validation_message
from app.robots.description import RobotDescription
from app.robots.ros2_joints import unwrap, wrap_pi
from app.robots.ros2_link import Ros2ArmConfig
from app.robots.simulated import SimulatedArm
from app.ros2 import names
from app.ros2.arm_topics import latch_robot_description
from app.ros2.messages import Header, JointState, JointTrajectory, Time
from app.ros2.participant import Participant, domain_id
from app.ros2.qos import SYSTEM_DEFAULT, QosProfile

MIN_STATE_RATE_HZ: Final = 100.0
MAX_STATE_RATE_HZ: Final = 1000.0
COMMAND_QOS: Final = QosProfile("reliable", 1000)


@dataclass(frozen=True)
class _Trajectory:
    t0: float  # s, the follower's clock: when the trajectory starts
    start: np.ndarray  # (dof,) the state before its first point (continuous joints on the first point's turn)
    times: np.ndarray  # (n,) s after t0 of each point
    points: np.ndarray  # (n, dof)


class TrajectoryFollower:
    """joint_trajectory_controller's topic interface for one arm, positions only (module docstring)."""

    def __init__(self, joint_names: tuple[str, ...], continuous: np.ndarray) -> None:
        self.joint_names = joint_names
        self._continuous = np.asarray(continuous, dtype=bool)
        self._where = {n: i for i, n in enumerate(joint_names)}
        self._trajectory: _Trajectory | None = None

    def accept(self, msg: JointTrajectory, now: float, now_wall_ns: int, current: np.ndarray) -> str | None:
        """Take `msg` as the trajectory from now on (None), or refuse it as the controller would (the reason)."""
        dof = len(self.joint_names)
        if len(msg.joint_names) != dof:
            return "Joints on incoming trajectory don't match the controller joints."
        if not msg.joint_names:
            return "Empty joint names on incoming trajectory."
        if not msg.points:
            return "Empty trajectory received."
        order = []
        for name in msg.joint_names:
            if name not in self._where:
                return f"Incoming joint {name} doesn't match the controller's joints."
            order.append(self._where[name])
        if len(set(order)) != dof:
            return "Joints on incoming trajectory don't match the controller joints."
        last = msg.points[-1]
        if any(abs(v) > np.finfo(np.float32).eps for v in last.velocities):
            return "Velocity of last trajectory point is not zero."
        times = np.array([p.time_from_start.to_seconds() for p in msg.points])
        if np.any(np.diff(times) <= 0):
            return "Time between points is not strictly increasing."
        stamp_ns = msg.header.stamp.to_ns()
        t0 = now if stamp_ns == 0 else now + (stamp_ns - now_wall_ns) / 1e9
        if stamp_ns != 0 and t0 + times[-1] < now:
            return "Received trajectory with non-zero start time that ends in the past."
        points = np.empty((len(msg.points), dof))
        for k, p in enumerate(msg.points):
            if len(p.positions) != dof:
                return f"Mismatch between joint_names size ({dof}) and positions ({len(p.positions)}) at point #{k}."
            if not all(math.isfinite(v) for v in p.positions):
                return f"Non-finite positions at point #{k}."
            points[k, order] = p.positions
        start = unwrap(current, points[0], self._continuous)  # the controller's wraparound_joint
        self._trajectory = _Trajectory(t0, start, times, points)
        return None

    def sample(self, now: float) -> np.ndarray | None:
        """The desired position at `now` (None before any trajectory: the arm holds what it has)."""
        tr = self._trajectory
        if tr is None:
            return None
        t = now - tr.t0
        if t <= 0:
            return tr.start.copy()
        k = int(np.searchsorted(tr.times, t))
        if k >= len(tr.times):
            return tr.points[-1].copy()
        t_prev, p_prev = (0.0, tr.start) if k == 0 else (tr.times[k - 1], tr.points[k - 1])
        span = tr.times[k] - t_prev
        if span <= 0:
            return tr.points[k].copy()
        return p_prev + (tr.points[k] - p_prev) * ((t - t_prev) / span)


class Ros2StandIn:
    """A simulated arm on the ROS 2 graph (module docstring). `run(stop)` until `stop` is set."""

    def __init__(self, arm: SimulatedArm, config: Ros2ArmConfig, *, update_rate_hz: float = 1000.0,
                 state_rate_hz: float = 1000.0, record_receipts: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(update_rate_hz) and 0 < update_rate_hz <= 5000):
            raise ValueError(f"update_rate_hz must be in (0, 5000], got {update_rate_hz}")
        if not MIN_STATE_RATE_HZ <= state_rate_hz <= MAX_STATE_RATE_HZ:
            raise ValueError(f"state_rate_hz must be {MIN_STATE_RATE_HZ:.0f}-{MAX_STATE_RATE_HZ:.0f} Hz, got "
                             f"{state_rate_hz}")
        self.arm = arm
        self.config = config
        d: RobotDescription = arm.description
        self.joint_names = tuple(config.joint_prefix + n for n in d.joint_names)
        self._continuous = np.array(d.continuous or (False,) * d.dof, dtype=bool)
        self.follower = TrajectoryFollower(self.joint_names, self._continuous)
        self.update_rate_hz = float(update_rate_hz)
        self.state_every = max(1, round(update_rate_hz / state_rate_hz))  # updates per published state
        self.record_receipts = record_receipts
        self.receipts: list[tuple[int, int]] = []  # (writer's timestamp, arrival), ns, wall clock
        self.received = 0
        self.refused: Counter[str] = Counter()
        self.states_published = 0
        self._clock = clock

    def run(self, stop: threading.Event, on_ready: Callable[[], None] | None = None) -> None:
        c = self.config
        with Participant(domain_id(c.domain_id), namespace=c.namespace, config=c.dds_config) as p:
            # keep 1000 (a second at 1 kHz): a busy machine's stall loses none, so each is counted; taken in
            # order, each still replaces the last, as the controller's
            commands = p.reader(c.command_topic, JointTrajectory, COMMAND_QOS)
            states = p.writer(c.state_topic, JointState, SYSTEM_DEFAULT)
            latch_robot_description(p, self.arm.description.urdf_path.read_text())
            if on_ready is not None:
                on_ready()
            period = 1.0 / self.update_rate_hz
            next_t = self._clock()
            k = 0
            while not stop.is_set():
                delay = next_t - self._clock()
                if delay > 0:
                    commands.wait(delay)
                for msg, info in commands.take():
                    self._command(msg, info.source_timestamp)
                now = self._clock()
                if now < next_t:
                    continue
                state = self.arm.read_state()
                q_des = self.follower.sample(now)
                if q_des is not None:  # the hardware takes a continuous joint's command on its own turn
                    self.arm.send_target(unwrap(q_des, state.q, self._continuous))
                if k % self.state_every == 0:
                    states.write(self._joint_state(state.q, state.dq, state.tau))
                    self.states_published += 1
                k += 1
                next_t += period
                if next_t < now:  # fell behind (a stall): the next update is one period from now
                    next_t = now + period

    def _command(self, msg: JointTrajectory, source_ns: int) -> None:
        arrived = time.time_ns()
        self.received += 1
        if self.record_receipts:
            self.receipts.append((source_ns, arrived))
        reason = self.follower.accept(msg, self._clock(), arrived, self.arm.read_state().q)
        if reason is not None:
            self.refused[reason] += 1

    def _joint_state(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray | None) -> JointState:
        shown = q.copy()
        shown[self._continuous] = wrap_pi(q[self._continuous])
        return JointState(header=Header(stamp=Time.from_ns(time.time_ns())), name=list(self.joint_names),
                          position=shown.tolist(), velocity=dq.tolist(),
                          effort=[] if tau is None else tau.tolist())

    def summary(self) -> dict:
        return {"received": self.received, "refused": dict(self.refused), "states_published": self.states_published}


def make_arm(physics: str, control_rate_hz: float) -> SimulatedArm:
    """The simulated Gen3 the stand-in runs: "mujoco" (MujocoGen3) or "kinematic" (SimGen3), real time."""
    if physics == "mujoco":
        from app.robots.mujoco_sim import MujocoGen3  # MuJoCo loads only when asked for

        return MujocoGen3(control_rate_hz=control_rate_hz, realtime=True)
    if physics == "kinematic":
        from app.robots.sim import SimGen3

        return SimGen3(control_rate_hz=control_rate_hz, realtime=True)
    raise ValueError(f"unknown physics {physics!r}; choose mujoco or kinematic")


def cli_main(args: argparse.Namespace) -> int:
    try:
        settings = Settings(**overrides(args, Settings))
    except ValidationError as exc:
        print(f"embody robot ros2: {validation_message(exc)}", file=sys.stderr)
        return 2
    config = Ros2ArmConfig.from_settings(settings)
    stand_in = Ros2StandIn(make_arm(args.physics, args.control_rate_hz), config,
                           update_rate_hz=args.update_rate_hz, state_rate_hz=args.state_rate_hz,
                           record_receipts=args.receipts is not None)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.duration is not None:
        threading.Timer(args.duration, stop.set).start()

    def announce() -> None:
        rate = args.update_rate_hz / stand_in.state_every
        print(f"stand-in Gen3 ({args.physics}) on ROS 2 domain {domain_id(config.domain_id)}"
              f"{' (loopback only)' if settings.ros2_loopback else ''}: "
              f"{names.fully_qualified(config.state_topic, config.namespace)} at {rate:g} Hz, following "
              f"{names.fully_qualified(config.command_topic, config.namespace)}; Ctrl-C stops", flush=True)

    with stand_in.arm:
        stand_in.run(stop, on_ready=announce)
    if args.receipts is not None:
        Path(args.receipts).write_text(json.dumps({**stand_in.summary(), "receipts": stand_in.receipts}))
    print(f"stand-in stopped: {json.dumps(stand_in.summary())}", flush=True)
    return 0
