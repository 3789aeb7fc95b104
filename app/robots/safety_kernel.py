"""The safety filter's per-joint law, compiled: `step` (the clock, the input checks, then `follow`) is what
`SafetyFilter.filter` runs on every target.

Kept apart from `app.robots.safety` so that module stays the readable contract (guarantees, vocabulary, state)
and this one the arithmetic. The source is plain Python over floats and arrays (see `app.core.jit`): the tests
run it interpreted and compiled and require the same results, and the filter's property tests run on it.

Per joint `j`, with `dt > 0`: a continuous joint's target is moved by whole turns to the one nearest the last
command; the goal is the target clamped into the band; the joint moves with the goal's own velocity (from the
previous goal) plus a closing speed that still allows stopping on the goal within `amax` (the discrete braking
law of `app.robots.planning`), limited to `amax * dt` of change from the last velocity and to `vmax`; a step
that would leave the band (braking overshoot at a limit) ends on the limit. With `dt == 0` nothing moves.
"""

from __future__ import annotations

import math

import numpy as np

from app.core.jit import kernel
from app.robots.planning import braking_speed_scalar

#: per-joint flags in `follow`'s result, each one of `SafetyResult.actions`' words
UNWRAPPED = 1  # unwrapped:<joint>
CLAMPED_POSITION = 2  # clamped_position:<joint> (the target was outside the band)
OUTSIDE_POSITION = 4  # clamped_position:<joint> (the step would have left the band)
CLAMPED_VELOCITY = 8  # clamped_velocity:<joint>
CLAMPED_ACCELERATION = 16  # clamped_acceleration:<joint>

#: bits of `follow`'s status
ANY_LIMITED = 1  # some joint did not reach its goal this step
ALL_CLOSE = 2  # every joint ends within `done_tol` of its goal
ANY_FLAG = 4  # some joint has a flag: the caller words the actions
REFUSED = 8  # (`step`) the caller asked for the clock update only: nothing moved
NONFINITE = 16  # (`step`) the target has NaN or inf: nothing moved
WRONG_SHAPE = 32  # (`step`) the target is not a (dof,) vector: nothing moved

#: `step`'s clock array: [time of the last command (or of arming), time of the last target (the watchdog's)]
T_LAST, T_TARGET = 0, 1

#: rows of the (3, dof) state array: the last command, the velocity (rad/s) the last two commands imply, the
#: last (clamped) goal
LAST, VELOCITY, PREV_GOAL = 0, 1, 2
#: rows of the (4, dof) limits array: the band (lower, upper), vmax (rad/s), amax (rad/s^2)
LOWER, UPPER, VMAX, AMAX = 0, 1, 2, 3

_SIGNATURE = ("Tuple((float64[::1], int64[::1], int64))(float64[::1], float64[:, ::1], boolean, float64[:, ::1], "
              "boolean[::1], float64, float64)")


@kernel(_SIGNATURE)
def follow(target: np.ndarray, state: np.ndarray, has_prev: bool, limits: np.ndarray, continuous: np.ndarray,
           dt: float, done_tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """One step toward `target` (rad, finite, (dof,)). Updates `state` in place (rows LAST, VELOCITY, PREV_GOAL);
    returns (the command as a new array, per-joint flags, status bits). `has_prev`: the PREV_GOAL row holds the
    previous step's goal (False after a hold or a pause: the goal's own velocity is then taken as 0)."""
    last, velocity, prev_goal = state[LAST], state[VELOCITY], state[PREV_GOAL]
    lower, upper, vmax, amax = limits[LOWER], limits[UPPER], limits[VMAX], limits[AMAX]
    n = target.shape[0]
    out = np.empty(n)
    flags = np.zeros(n, dtype=np.int64)
    two_pi = 2.0 * math.pi
    any_limited = False
    all_close = True
    any_flag = False
    for j in range(n):
        lj = last[j]
        t = target[j]
        f = 0
        if continuous[j]:
            u = lj + (t - lj + math.pi) % two_pi - math.pi  # the turn nearest the last command
            if abs(u - t) > 1e-9:  # whole turns; below that it is rounding, keep the input
                f |= UNWRAPPED
                t = u
        g = min(max(t, lower[j]), upper[j])
        clamped = g != t
        if clamped:
            f |= CLAMPED_POSITION
        error = g - lj
        if dt > 0.0:
            # move with the goal's own velocity, plus close the rest no faster than still allows stopping on it
            v_goal = (g - prev_goal[j]) / dt if has_prev else 0.0
            rest = error - v_goal * dt
            adt = amax[j] * dt
            sign = 1.0 if rest > 0.0 else (-1.0 if rest < 0.0 else 0.0)
            v = v_goal + sign * braking_speed_scalar(abs(rest), amax[j], dt)
            v = min(max(v, velocity[j] - adt), velocity[j] + adt)
            v = min(max(v, -vmax[j]), vmax[j])
            q = lj + v * dt
            on_goal = abs(q - g) <= 1e-10
            if on_goal:
                q = g
            if q < lower[j] or q > upper[j]:  # braking overshoot at a limit: the limit wins
                if not clamped:
                    f |= OUTSIDE_POSITION
                q = min(max(q, lower[j]), upper[j])
            velocity[j] = (q - lj) / dt
            if not on_goal:
                any_limited = True
                f |= CLAMPED_VELOCITY if abs(error / dt) > vmax[j] else CLAMPED_ACCELERATION
        else:  # no time has passed: nothing may move (the velocity estimate is kept)
            q = lj
            if abs(error) > 1e-12:
                any_limited = True
                f |= CLAMPED_VELOCITY
        out[j] = q
        last[j] = q
        prev_goal[j] = g
        if abs(g - q) > done_tol:
            all_close = False
        if f:
            flags[j] = f
            any_flag = True
    status = (ANY_LIMITED if any_limited else 0) | (ALL_CLOSE if all_close else 0) | (ANY_FLAG if any_flag else 0)
    return out, flags, status


@kernel("boolean(float64[::1])")
def all_finite(x: np.ndarray) -> bool:
    """No NaN or inf in `x`."""
    for v in x:  # noqa: SIM110 (a generator is not compiled as a loop)
        if not math.isfinite(v):
            return False
    return True


_STEP_SIGNATURE = ("Tuple((float64[::1], int64[::1], int64))(float64[::1], float64, float64[::1], float64[:, ::1], "
                   "boolean, boolean, float64[:, ::1], boolean[::1], float64, float64, float64)")


@kernel(_STEP_SIGNATURE)
def step(target: np.ndarray, now: float, clock: np.ndarray, state: np.ndarray, has_prev: bool, refuse: bool,
         limits: np.ndarray, continuous: np.ndarray, max_dt: float, min_dt: float,
         done_tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """A target received at `now` (s): the clock first (`clock`, in place), then, unless `refuse`, the target has
    the wrong length or is not finite (status REFUSED / WRONG_SHAPE / NONFINITE, nothing else touched), `follow`
    with the step the clamps allow: `dt = min(max(now - last time, 0), max_dt)`, 0 below `min_dt`; a pause
    longer than `max_dt` forgets the goal's velocity. A non-finite `now` counts as no time and leaves the clock
    alone."""
    finite_now = math.isfinite(now)
    real_dt = now - clock[T_LAST] if finite_now else 0.0
    dt = min(max(real_dt, 0.0), max_dt)
    if dt < min_dt:
        dt = 0.0
    gap = real_dt > max_dt
    if finite_now:
        clock[T_LAST] = max(clock[T_LAST], now)
        clock[T_TARGET] = max(clock[T_TARGET], now)
    if refuse:
        return np.empty(0), np.empty(0, dtype=np.int64), REFUSED
    if target.shape[0] != state.shape[1]:
        return np.empty(0), np.empty(0, dtype=np.int64), WRONG_SHAPE
    if not all_finite(target):
        return np.empty(0), np.empty(0, dtype=np.int64), NONFINITE
    return follow(target, state, has_prev and not gap, limits, continuous, dt, done_tol)
