"""`SimGen3`: a simulated arm that moves toward its latest target within its velocity and acceleration limits.

The simulation is a per-joint rate limiter at a fixed control rate, like the position servo of a real arm: each
step the joint velocity is pulled toward the speed that still allows braking to rest at the target
(`|v| <= sqrt(2 a |error|)`, in its exact discrete-time form, so it stops on the target without overshoot), changing by at most `a * dt` per step and never
faster than `vmax`. Targets can jump anywhere; the state never moves faster or accelerates harder than the
description's limits. Tool poses come from Pinocchio (`app.robots.kinematics`).

Two clocks:
- `realtime=True` (the console and the service): `connect()` starts a daemon thread that steps at
  `control_rate_hz` on an absolute `time.monotonic()` schedule, so the rate does not drift with the step cost.
- `realtime=False` (tests, deterministic data generation): nothing moves until the caller runs `step(n)`;
  the state's time is `steps * dt` from 0.

Thread-safe: one lock guards the state; `read_state()` returns copies.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pinocchio as pin

from app.core.errors import DeviceNotConnectedError, EmbodyError
from app.robots.description import RobotDescription, get_robot
from app.robots.driver import RobotDriver, RobotState, ToolPose
from app.robots.kinematics import Kinematics
from app.robots.planning import braking_speed

#: Ticks the real-time loop may fall behind and still catch up (beyond that it skips them: after a long stall,
#: e.g. a suspended process, the arm must not replay seconds of motion at once).
MAX_CATCH_UP_STEPS = 10


class SimGen3(RobotDriver):
    """A simulated Kinova Gen3 (or any described arm): joint state, velocity and tool pose."""

    def __init__(
        self,
        description: RobotDescription | None = None,
        *,
        control_rate_hz: float = 250.0,
        initial_q: np.ndarray | None = None,
        realtime: bool = True,
    ) -> None:
        if control_rate_hz <= 0 or not math.isfinite(control_rate_hz):
            raise ValueError(f"control_rate_hz must be a positive number, got {control_rate_hz}")
        self.description = description if description is not None else get_robot("gen3")
        self.control_rate_hz = float(control_rate_hz)
        self.dt = 1.0 / self.control_rate_hz  # s per control step
        self.realtime = realtime
        self._lower, self._upper = self.description.limits()
        self._vmax = np.array(self.description.velocity_limits, dtype=float)
        self._amax = np.array(self.description.acceleration_limits, dtype=float)
        self._kin = Kinematics(self.description)  # used under the lock only (not thread-safe)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False
        self._steps = 0
        self._t = 0.0
        q0 = np.array(self.description.home if initial_q is None else initial_q, dtype=float)
        self._check_shape(q0, "initial_q")
        self._q = np.clip(q0, self._lower, self._upper)
        self._dq = np.zeros_like(self._q)
        self._target = self._q.copy()

    # -- RobotDriver ----------------------------------------------------------------------------------------------
    def connect(self) -> None:
        """Start the simulation (and its control thread when real-time); connecting twice is a no-op."""
        with self._lock:
            if self._connected:
                return
            self._connected = True
            self._t = time.monotonic() if self.realtime else self._steps * self.dt
        if self.realtime:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="SimGen3-control", daemon=True)
            self._thread.start()

    def disconnect(self) -> None:
        """Stop the control thread; the arm keeps its last state (a later `connect()` resumes from it)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        with self._lock:
            self._connected = False
            self._dq[:] = 0.0  # a disconnected arm is braked

    @property
    def is_connected(self) -> bool:
        return self._connected

    def read_state(self) -> RobotState:
        with self._lock:
            self._require_connected()
            pose = self._kin.tool_pose(self._q)
            state_q, state_dq, target, t = self._q.copy(), self._dq.copy(), self._target.copy(), self._t
        quat = pin.Quaternion(pose.rotation)
        tool = ToolPose(xyz=(float(pose.translation[0]), float(pose.translation[1]), float(pose.translation[2])),
                        quat_wxyz=(float(quat.w), float(quat.x), float(quat.y), float(quat.z)))
        return RobotState(t=t, q=state_q, dq=state_dq, q_target=target, tool=tool)

    def send_target(self, q: np.ndarray) -> np.ndarray:
        """Set the joint target (rad); returns it after clipping to the arm's hard position limits.

        A target of the wrong shape or with NaN/inf raises `ValueError` (the safety filter refuses those before
        they get here; the driver still never stores one).
        """
        target = np.array(q, dtype=float)
        self._check_shape(target, "target")
        if not np.all(np.isfinite(target)):
            raise ValueError(f"target has non-finite values at joints {np.flatnonzero(~np.isfinite(target)).tolist()}")
        target = np.clip(target, self._lower, self._upper)
        with self._lock:
            self._require_connected()
            self._target = target
        return target.copy()

    # -- stepping ---------------------------------------------------------------------------------------------------
    def step(self, n: int = 1) -> RobotState:
        """Advance a `realtime=False` simulation by `n` control steps; returns the state after them."""
        if self.realtime:
            raise EmbodyError("step() drives a realtime=False SimGen3; this one runs its own control thread")
        with self._lock:
            self._require_connected()
            for _ in range(n):
                self._advance()
                self._t = self._steps * self.dt
        return self.read_state()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Put the arm at rest at `q` (default: home) with the target there too (experiments, tests)."""
        q_new = np.array(self.description.home if q is None else q, dtype=float)
        self._check_shape(q_new, "q")
        with self._lock:
            self._q = np.clip(q_new, self._lower, self._upper)
            self._dq = np.zeros_like(self._q)
            self._target = self._q.copy()

    def _advance(self) -> None:
        """One control step (caller holds the lock)."""
        dt = self.dt
        error = self._target - self._q
        reachable = np.minimum(self._vmax, braking_speed(np.abs(error), self._amax, dt))
        desired = np.sign(error) * reachable
        dv = np.clip(desired - self._dq, -self._amax * dt, self._amax * dt)
        self._dq = np.clip(self._dq + dv, -self._vmax, self._vmax)
        self._q = self._q + self._dq * dt
        self._steps += 1

    def _run(self) -> None:
        """The real-time loop: one `_advance` per tick of an absolute schedule."""
        next_tick = time.monotonic() + self.dt
        while not self._stop.is_set():
            delay = next_tick - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            now = time.monotonic()
            behind = int((now - next_tick) / self.dt)
            if behind > MAX_CATCH_UP_STEPS:  # a stall: skip the missed ticks instead of replaying them
                next_tick += behind * self.dt
                behind = 0
            with self._lock:
                for _ in range(behind + 1):
                    self._advance()
                self._t = now
            next_tick += (behind + 1) * self.dt

    # -- helpers ------------------------------------------------------------------------------------------------------
    def _require_connected(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError(f"{type(self).__name__} ({self.description.name}) is not connected; "
                                          "call connect() or use it as a context manager")

    def _check_shape(self, q: np.ndarray, what: str) -> None:
        if q.shape != (self.description.dof,):
            raise ValueError(f"{what} must have shape ({self.description.dof},) for {self.description.name}, "
                             f"got {q.shape}")
