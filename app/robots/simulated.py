"""`SimulatedArm`: what the simulated drivers (`SimGen3`, `MujocoGen3`) share behind `RobotDriver`.

Each simulation advances in fixed steps of `dt` seconds and has two clocks:
- `realtime=True` (the console and the service): `connect()` starts a daemon thread that wakes at
  `wake_rate_hz` on an absolute `time.monotonic()` schedule and advances the steps due since the last wake, so
  the rate does not drift with the step cost. After a stall (more than `catch_up_steps` due, e.g. a suspended
  process) it advances `after_stall_steps` and skips the rest: the arm must not replay seconds of motion at once.
- `realtime=False` (tests, benchmarks, deterministic data generation): nothing moves until the caller runs
  `step(n)`.

This base holds the connection (connect, disconnect, the not-connected error), that schedule, and the checks of
the joint vectors a caller hands in (shape, finite values, clipping to the hard position limits). A subclass
keeps its state and implements `_advance_realtime` (the thread's steps), `_advance_stepped` (`step`'s),
`_start_clock` (the state's time at connect) and `read_state`/`send_target`.
"""

from __future__ import annotations

import math
import threading
import time
from abc import abstractmethod

import numpy as np

from app.core.errors import DeviceNotConnectedError, EmbodyError
from app.robots.description import RobotDescription
from app.robots.driver import RobotDriver, RobotState, ToolPose


def check_rate(name: str, rate: float) -> float:
    """`rate` as a float; `ValueError` unless it is a positive finite number."""
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"{name} must be a positive number, got {rate}")
    return float(rate)


def tool_pose(p: list[float]) -> ToolPose:
    """A tool pose from its 7 numbers: xyz, then the quaternion w, x, y, z."""
    return ToolPose(xyz=(p[0], p[1], p[2]), quat_wxyz=(p[3], p[4], p[5], p[6]))


class SimulatedArm(RobotDriver):
    """A simulated arm stepped at a fixed `dt`, by its own real-time thread or by the caller."""

    #: The most steps one wake of the real-time thread advances to catch up; beyond that it is a stall.
    catch_up_steps: int
    #: The steps a wake after a stall advances (the others are skipped).
    after_stall_steps: int
    #: The real-time thread's name.
    thread_name: str

    def __init__(self, description: RobotDescription, *, step_rate_hz: float, wake_rate_hz: float,
                 realtime: bool) -> None:
        self.description = description
        self.dt = 1.0 / step_rate_hz  # s per step
        self.wake_rate_hz = wake_rate_hz
        self.realtime = realtime
        self._lower, self._upper = description.limits()
        self._shape = (description.dof,)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False
        self._steps = 0

    # -- RobotDriver ----------------------------------------------------------------------------------------------
    def connect(self) -> None:
        """Start the simulation (and its thread when real-time); connecting twice is a no-op."""
        with self._lock:
            if self._connected:
                return
            self._connected = True
            self._start_clock(time.monotonic() if self.realtime else self._steps * self.dt)
        if self.realtime:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
            self._thread.start()

    def disconnect(self) -> None:
        """Stop the thread; the arm keeps its last state (a later `connect()` resumes from it)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        with self._lock:
            self._connected = False
            self._on_disconnect()

    @property
    def is_connected(self) -> bool:
        return self._connected

    def step(self, n: int = 1) -> RobotState:
        """Advance a `realtime=False` simulation by `n` steps; returns the state after them."""
        if self.realtime:
            raise EmbodyError(f"step() drives a realtime=False {type(self).__name__}; "
                              "this one runs its own thread")
        self._advance_stepped(n)
        return self.read_state()

    @property
    def steps(self) -> int:
        """Steps advanced so far."""
        return self._steps

    # -- what a subclass provides ---------------------------------------------------------------------------------
    @abstractmethod
    def _start_clock(self, t: float) -> None:
        """The state's time is `t` from now on (under the lock, at connect)."""

    def _on_disconnect(self) -> None:
        """What a disconnect does to the state (under the lock); nothing by default."""

    @abstractmethod
    def _advance_stepped(self, n: int) -> None:
        """`step(n)`: `n` steps of a connected `realtime=False` arm (raises when not connected)."""

    @abstractmethod
    def _advance_realtime(self, n: int, now: float) -> None:
        """The thread's `n` (> 0) steps at wall time `now`."""

    def _before_wake(self, now: float) -> None:
        """What the thread does at each wake before its steps (e.g. a pending reset); nothing by default."""

    # -- the real-time schedule -----------------------------------------------------------------------------------
    def _run(self) -> None:
        """Each wake advances the steps due on an absolute schedule from the thread's start."""
        period = 1.0 / self.wake_rate_hz
        start = time.monotonic()
        done = 0  # steps advanced since `start` (skipped ones included)
        next_wake = start + period
        while not self._stop.is_set():
            delay = next_wake - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            now = time.monotonic()
            self._before_wake(now)
            due = int((now - start) / self.dt) - done
            if due > self.catch_up_steps:  # a stall: skip the missed steps instead of replaying them
                done += due - self.after_stall_steps
                due = self.after_stall_steps
            if due > 0:
                self._advance_realtime(due, now)
                done += due
            next_wake += period
            if next_wake < now:
                next_wake = now + period

    # -- checks -----------------------------------------------------------------------------------------------------
    def _rest_q(self, q: np.ndarray | None, what: str) -> np.ndarray:
        """`q` (default: the description's home) checked for shape and clipped to the hard position limits."""
        q_new = np.array(self.description.home if q is None else q, dtype=float)
        self._check_shape(q_new, what)
        return np.clip(q_new, self._lower, self._upper)

    def _require_connected(self) -> None:
        if not self._connected:
            raise self._not_connected()

    def _not_connected(self) -> DeviceNotConnectedError:
        return DeviceNotConnectedError(f"{type(self).__name__} ({self.description.name}) is not connected; "
                                       "call connect() or use it as a context manager")

    def _check_shape(self, q: np.ndarray, what: str) -> None:
        if q.shape != self._shape:
            raise ValueError(f"{what} must have shape ({self.description.dof},) for {self.description.name}, "
                             f"got {q.shape}")

    @staticmethod
    def _non_finite(target: np.ndarray) -> ValueError:
        return ValueError(f"target has non-finite values at joints {np.flatnonzero(~np.isfinite(target)).tolist()}")
