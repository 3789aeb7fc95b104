"""Joint-space motion plans with velocity- and acceleration-limited timing (the paper's MoveIt step, replaced).

A plan is one straight line in joint space from `q0` to `q1`, every joint synchronised on it, timed with a
trapezoidal velocity profile along the line so that no joint exceeds its velocity or acceleration limit. Like a
sampling planner's output, the plan is a list of waypoints spaced evenly along the path, so their *times* are
uneven (dense in time where the arm is slow: at the start and the end). `resample` turns such a plan into the
fixed-rate samples the datasets and the networks use, through a cubic spline in time. `braking_speed` is the
stopping law the rate limiters (`SimGen3`, the safety filter) share.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline

from app.core.jit import kernel


def _path_limits(delta: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> tuple[float, float]:
    """Largest path speed and path acceleration (in path fraction per s, per s^2) that no joint violates."""
    moving = np.abs(delta) > 0.0
    sdot = float(np.min(vmax[moving] / np.abs(delta[moving])))
    sddot = float(np.min(amax[moving] / np.abs(delta[moving])))
    return sdot, sddot


def _trapezoid(sdot: float, sddot: float) -> tuple[float, float, float, float]:
    """(peak path speed, ramp time, path fraction covered by one ramp, duration) of the profile.

    The profile accelerates at `sddot` up to `sdot`, cruises, and brakes symmetrically; when the path is too
    short to reach `sdot` it is a triangle with peak `sqrt(sddot)`.
    """
    v = min(sdot, math.sqrt(sddot))
    t_ramp = v / sddot
    s_ramp = 0.5 * sddot * t_ramp**2
    return v, t_ramp, s_ramp, 2.0 * t_ramp + (1.0 - 2.0 * s_ramp) / v


def _trapezoid_times(s: np.ndarray, sdot: float, sddot: float) -> np.ndarray:
    """Times at which the path fraction `s` (0..1) is reached on the profile of `_trapezoid`."""
    v, t_ramp, s_ramp, duration = _trapezoid(sdot, sddot)
    t = np.empty_like(s)
    acc = s <= s_ramp
    dec = s >= 1.0 - s_ramp
    cruise = ~(acc | dec)
    t[acc] = np.sqrt(2.0 * s[acc] / sddot)
    t[cruise] = t_ramp + (s[cruise] - s_ramp) / v
    t[dec] = duration - np.sqrt(2.0 * np.clip(1.0 - s[dec], 0.0, None) / sddot)
    return t


def _waypoint_fractions(length: float, s_ramp: float, spacing: float, per_ramp: int, minimum: int) -> np.ndarray:
    """Path fractions of the waypoints: evenly spaced in path length within each phase of the profile.

    Like a time-optimal parameterisation's output, the phase switches (end of the ramp up, start of the ramp
    down) are waypoints, and each ramp holds at least `per_ramp` intervals, so a cubic spline through the
    waypoints follows the speed-up instead of overshooting it.
    """
    def segment(a: float, b: float, at_least: int) -> np.ndarray:
        n = max(at_least, math.ceil((b - a) * length / spacing))
        return np.linspace(a, b, n + 1)[:-1]

    cruise = 1.0 - 2.0 * s_ramp
    parts = [segment(0.0, s_ramp, per_ramp)]
    if cruise > 1e-12:
        parts.append(segment(s_ramp, 1.0 - s_ramp, max(1, minimum - 2 * per_ramp)))
    parts.append(segment(1.0 - s_ramp, 1.0, per_ramp))
    parts.append(np.ones(1))
    return np.concatenate(parts)


def braking_speed(distance: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
    """The largest speed from which braking by `accel * dt` per step stops within `distance` (per joint).

    Exact for a fixed-step rate limiter whose step moves by the new velocity times dt (`SimGen3`, the safety
    filter): from `v` the joint covers `dt * sum_j max(v - j a dt, 0)`, piecewise linear in `v`; this inverts
    it. Never above the continuous `sqrt(2 a d)`, and a stop ends exactly on the target (the last step is
    `d / dt`). `dt` must be positive.
    """
    adt = accel * dt
    # m: how many whole speed decrements fit, the largest integer with dt * adt * m (m + 1) / 2 <= distance
    m = np.floor((np.sqrt(1.0 + 8.0 * distance / (dt * adt)) - 1.0) / 2.0)
    return (distance / dt + adt * m * (m + 1.0) / 2.0) / (m + 1.0)


@kernel("float64(float64, float64, float64)")
def braking_speed_scalar(distance: float, accel: float, dt: float) -> float:
    """`braking_speed` for one joint, compiled (the safety filter's and the simulator's kernels call it): the
    same law, the same IEEE operations, without numpy's per-call cost."""
    adt = accel * dt
    m = float(math.floor((math.sqrt(1.0 + 8.0 * distance / (dt * adt)) - 1.0) / 2.0))
    return (distance / dt + adt * m * (m + 1.0) / 2.0) / (m + 1.0)


def plan_joint_trajectory(
    q0: np.ndarray,
    q1: np.ndarray,
    vmax: np.ndarray,
    amax: np.ndarray,
    *,
    waypoint_spacing: float = 0.05,
    ramp_waypoints: int = 6,
    min_waypoints: int = 16,
) -> tuple[np.ndarray, np.ndarray]:
    """A rest-to-rest straight joint-space plan: `(times (K,), q (K, dof))`, times uneven, starting at 0.

    Waypoints are spaced about `waypoint_spacing` rad apart along the line (Euclidean joint-space length)
    within each phase of the profile, at least `ramp_waypoints` intervals per ramp and `min_waypoints` in all;
    `q[0] == q0` and `q[-1] == q1` exactly. `vmax`, `amax`: per-joint limits (rad/s,
    rad/s^2), scalars or (dof,). Identical endpoints give a single waypoint at time 0.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if q0.shape != q1.shape or q0.ndim != 1:
        raise ValueError(f"q0 and q1 must be (dof,) vectors of the same length, got {q0.shape} and {q1.shape}")
    vmax = np.broadcast_to(np.asarray(vmax, dtype=float), q0.shape)
    amax = np.broadcast_to(np.asarray(amax, dtype=float), q0.shape)
    if np.any(vmax <= 0) or np.any(amax <= 0):
        raise ValueError("velocity and acceleration limits must be positive")
    delta = q1 - q0
    length = float(np.linalg.norm(delta))
    if length == 0.0:
        return np.zeros(1), q0[None, :].copy()
    sdot, sddot = _path_limits(delta, vmax, amax)
    _, _, s_ramp, _ = _trapezoid(sdot, sddot)
    s = _waypoint_fractions(length, s_ramp, waypoint_spacing, ramp_waypoints, min_waypoints)
    times = _trapezoid_times(s, sdot, sddot)
    q = q0 + s[:, None] * delta
    q[0], q[-1] = q0, q1
    return times, q


def resample(times: np.ndarray, q: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-rate samples `(t (M,), q (M, dof))` of a rest-to-rest plan through a cubic spline in time.

    The spline is clamped (zero velocity at both ends, as the plan starts and ends at rest). Samples run at
    `k / rate_hz` from 0 until the first one at or after the plan's end; samples past the end hold the final
    waypoint, so the first and last samples equal the plan's endpoints exactly.
    """
    times = np.asarray(times, dtype=float)
    q = np.asarray(q, dtype=float)
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if times.ndim != 1 or q.ndim != 2 or len(times) != len(q):
        raise ValueError(f"times (K,) and q (K, dof) must match, got {times.shape} and {q.shape}")
    if len(times) == 1:
        return np.zeros(1), q.copy()
    duration = float(times[-1] - times[0])
    count = math.ceil(duration * rate_hz - 1e-9) + 1
    t = np.arange(count) / rate_hz
    spline = CubicSpline(times - times[0], q, axis=0, bc_type="clamped")
    out = spline(np.minimum(t, duration))
    out[0] = q[0]
    out[t >= duration] = q[-1]
    return t, out
