"""`SimGen3`: a simulated arm that moves toward its latest target within its velocity and acceleration limits.

The simulation is a per-joint rate limiter at a fixed control rate, like the position servo of a real arm: each
step the joint velocity is pulled toward the speed that still allows braking to rest at the target
(`|v| <= sqrt(2 a |error|)`, in its exact discrete-time form, so it stops on the target without overshoot), changing by at most `a * dt` per step and never
faster than `vmax`. Targets can jump anywhere; the state never moves faster or accelerates harder than the
description's limits. Tool poses come from the compiled forward kinematics of `app.robots.fast_kinematics`
(identical to Pinocchio's).

The two clocks, the connection and the input checks are `app.robots.simulated.SimulatedArm`'s: real time, a
thread that takes one step per tick of `control_rate_hz`; stepped, nothing moves until the caller runs
`step(n)`, and the state's time is `steps * dt` from 0.

Thread-safe: one lock guards the state; `read_state()` returns copies. The step, the target's check-and-clip and
the tool pose are compiled kernels (`app.core.jit`) that release the GIL: the 250 Hz control thread then holds
the interpreter for a few microseconds per tick instead of a dozen numpy calls, and competes less with the
service's event loop.
"""

from __future__ import annotations

import math

import numpy as np

from app.core.jit import kernel
from app.robots.description import RobotDescription, get_robot
from app.robots.driver import RobotState
from app.robots.fast_kinematics import ToolPoseKernel
from app.robots.kinematics import Kinematics
from app.robots.planning import braking_speed_scalar
from app.robots.simulated import SimulatedArm, check_rate, tool_pose

#: Ticks the real-time loop may fall behind and still catch up (beyond that it skips them: after a long stall,
#: e.g. a suspended process, the arm must not replay seconds of motion at once).
MAX_CATCH_UP_STEPS = 10


@kernel("void(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64, int64)")
def advance(q: np.ndarray, dq: np.ndarray, target: np.ndarray, vmax: np.ndarray, amax: np.ndarray, dt: float,
            steps: int) -> None:
    """`steps` control steps of the rate limiter, updating `q` and `dq` in place.

    Per joint, the same IEEE operations as the numpy law it replaces (and `np.sign`, `np.minimum`, `np.clip`'s
    comparisons): `reachable = min(vmax, braking_speed(|e|, amax, dt))` for the error `e = target - q`, the
    velocity pulled toward `sign(e) * reachable` by at most `amax * dt` and clipped to `vmax`, then
    `q += dq * dt`."""
    for _ in range(steps):
        for j in range(q.shape[0]):
            error = target[j] - q[j]
            v_max = vmax[j]
            brake = braking_speed_scalar(abs(error), amax[j], dt)
            reachable = v_max if (v_max <= brake or v_max != v_max) else brake
            if error > 0.0:
                desired = reachable
            elif error < 0.0:
                desired = -1.0 * reachable
            elif error == 0.0:
                desired = 0.0 * reachable
            else:
                desired = error  # NaN, as np.sign(NaN) * reachable
            adt = amax[j] * dt
            dv = desired - dq[j]
            if dv == dv:  # np.clip keeps a NaN
                dv = dv if dv > -adt else -adt
                dv = dv if dv < adt else adt
            v = dq[j] + dv
            if v == v:
                v = v if v > -v_max else -v_max
                v = v if v < v_max else v_max
            dq[j] = v
            q[j] = q[j] + v * dt


@kernel("boolean(float64[:], float64[::1], float64[::1], float64[::1])")
def clip_target(target: np.ndarray, lower: np.ndarray, upper: np.ndarray, out: np.ndarray) -> bool:
    """`out = np.clip(target, lower, upper)` when every value is finite (True); False, `out` untouched, when one
    is NaN or infinite (the caller words the error). One call instead of copy, isfinite, all and clip."""
    n = target.shape[0]
    for j in range(n):
        if not math.isfinite(target[j]):
            return False
    for j in range(n):
        x = target[j]
        lo = lower[j]
        hi = upper[j]
        x = x if x > lo else lo
        out[j] = x if x < hi else hi
    return True


class SimGen3(SimulatedArm):
    """A simulated Kinova Gen3 (or any described arm): joint state, velocity and tool pose."""

    catch_up_steps = MAX_CATCH_UP_STEPS + 1  # the tick due and the ones it is behind
    after_stall_steps = 1
    thread_name = "SimGen3-control"

    def __init__(
        self,
        description: RobotDescription | None = None,
        *,
        control_rate_hz: float = 250.0,
        initial_q: np.ndarray | None = None,
        realtime: bool = True,
    ) -> None:
        rate = check_rate("control_rate_hz", control_rate_hz)
        super().__init__(description if description is not None else get_robot("gen3"), step_rate_hz=rate,
                         wake_rate_hz=rate, realtime=realtime)
        self.control_rate_hz = rate
        self.servo_rate_hz = rate  # a tick per control step: faster ticks would wait for the arm's next step
        self._vmax = np.array(self.description.velocity_limits, dtype=float)
        self._amax = np.array(self.description.acceleration_limits, dtype=float)
        self._pose_into = ToolPoseKernel(Kinematics(self.description)).pose_into  # stateless: any thread
        self._pose = np.empty(7)  # the tool pose buffer (under the lock)
        self._t = 0.0
        self._q = self._rest_q(initial_q, "initial_q")
        self._dq = np.zeros_like(self._q)
        self._target = self._q.copy()

    # -- RobotDriver ----------------------------------------------------------------------------------------------
    def read_state(self) -> RobotState:
        with self._lock:
            if not self._connected:
                raise self._not_connected()
            self._pose_into(self._q, self._pose)
            p = self._pose.tolist()
            state_q, state_dq, target, t = self._q.copy(), self._dq.copy(), self._target.copy(), self._t
        return RobotState(t=t, q=state_q, dq=state_dq, q_target=target, tool=tool_pose(p))

    def send_target(self, q: np.ndarray) -> np.ndarray:
        """Set the joint target (rad); returns it after clipping to the arm's hard position limits.

        A target of the wrong shape or with NaN/inf raises `ValueError` (the safety filter refuses those before
        they get here; the driver still never stores one).
        """
        target = np.asarray(q, dtype=np.float64)  # no copy for a float64 array: `clip_target` makes the new one
        if target.shape != self._shape:
            self._check_shape(target, "target")
        clipped = np.empty(self._shape)
        if not clip_target(target, self._lower, self._upper, clipped):
            raise self._non_finite(target)
        with self._lock:
            if not self._connected:
                raise self._not_connected()
            self._target = clipped
        return clipped.copy()

    # -- stepping ---------------------------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None) -> None:
        """Put the arm at rest at `q` (default: home) with the target there too (experiments, tests)."""
        q_new = self._rest_q(q, "q")
        with self._lock:
            self._q = q_new
            self._dq = np.zeros_like(self._q)
            self._target = self._q.copy()

    def _start_clock(self, t: float) -> None:
        self._t = t

    def _on_disconnect(self) -> None:
        self._dq[:] = 0.0  # a disconnected arm is braked

    def _advance_stepped(self, n: int) -> None:
        with self._lock:
            self._require_connected()
            if n > 0:
                self._advance(n)
                self._t = self._steps * self.dt

    def _advance_realtime(self, n: int, now: float) -> None:
        with self._lock:
            self._advance(n)
            self._t = now

    def _advance(self, n: int = 1) -> None:
        """`n` control steps (caller holds the lock): `advance` updates `_q` and `_dq` in place."""
        advance(self._q, self._dq, self._target, self._vmax, self._amax, self.dt, n)
        self._steps += n
