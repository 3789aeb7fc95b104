"""The compiled safety law against an independent oracle: the filter's previous pure-Python implementation
(per joint, in plain floats), kept here verbatim as the reference. Same commands bit for bit, same actions, on
long random streams with jumps, pauses, holds, continuous-joint crossings and limit overshoots; and the kernel
compiled equals its own source interpreted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.jit import interpreted
from app.robots import safety_kernel
from app.robots.description import get_robot
from app.robots.safety import SOFT_START_DONE, SafetyConfig, SafetyFilter

GEN3 = get_robot("gen3")


def _braking(distance: float, accel: float, dt: float) -> float:
    """The largest speed from which braking by `accel * dt` per step stops within `distance`, derived here
    without `planning.braking_speed`: from speed v the steps are v, v - adt, ..., so with m whole decrements
    before the last step the joint covers dt * (m + 1) * v - dt * adt * m (m + 1) / 2; the largest m whose
    decrements alone fit, dt * adt * m (m + 1) / 2 <= distance, is found by integer search, then that
    distance solved for v."""
    adt = accel * dt
    unit = dt * adt
    m = math.isqrt(int(2.0 * distance / unit))  # a start near the answer, corrected below
    while m > 0 and unit * m * (m + 1) / 2.0 > distance:
        m -= 1
    while unit * (m + 1) * (m + 2) / 2.0 <= distance:
        m += 1
    return (distance / dt + adt * m * (m + 1.0) / 2.0) / (m + 1.0)


class OracleFollow:
    """The previous `SafetyFilter._follow` (before the kernel), its state in lists."""

    def __init__(self, f: SafetyFilter) -> None:
        self.names = f.description.joint_names
        self.lower, self.upper = f.lower.tolist(), f.upper.tolist()
        self.vmax, self.amax = f.vmax.tolist(), f.amax.tolist()
        self.continuous = list(f.description.continuous)
        self.last = f.last_command.tolist()
        self.vel = [0.0] * len(self.last)
        self.prev: list[float] | None = None
        self.soft_start = True

    def hold(self) -> None:
        self.vel = [0.0] * len(self.last)
        self.prev = None
        self.soft_start = True

    def follow(self, tgt: list[float], dt: float, gap: bool) -> tuple[list[float], tuple[str, ...]]:
        actions: list[str] = ["soft_start"] if self.soft_start else []
        names, last, vel = self.names, self.last, self.vel
        prev = None if self.prev is None or gap else self.prev
        n = len(tgt)
        goals, out, new_vel = [0.0] * n, [0.0] * n, [0.0] * n
        clamped_pos, outside_pos, too_fast_v, limited_a = [], [], [], []
        any_limited, all_close = False, True
        for j, t in enumerate(tgt):
            lj = last[j]
            if self.continuous[j]:
                u = lj + (t - lj + math.pi) % (2.0 * math.pi) - math.pi
                if abs(u - t) > 1e-9:
                    actions.append(f"unwrapped:{names[j]}")
                    t = u
            g = min(max(t, self.lower[j]), self.upper[j])
            clamped = g != t
            if clamped:
                clamped_pos.append(names[j])
            goals[j] = g
            error = g - lj
            if dt > 0.0:
                v_goal = (g - prev[j]) / dt if prev is not None else 0.0
                rest = error - v_goal * dt
                adt = self.amax[j] * dt
                v = v_goal + ((rest > 0.0) - (rest < 0.0)) * _braking(abs(rest), self.amax[j], dt)
                v = min(max(v, vel[j] - adt), vel[j] + adt)
                v = min(max(v, -self.vmax[j]), self.vmax[j])
                q = lj + v * dt
                on_goal = abs(q - g) <= 1e-10
                if on_goal:
                    q = g
                if q < self.lower[j] or q > self.upper[j]:
                    if not clamped:
                        outside_pos.append(names[j])
                    q = min(max(q, self.lower[j]), self.upper[j])
                new_vel[j] = (q - lj) / dt
                if not on_goal:
                    any_limited = True
                    (too_fast_v if abs(error / dt) > self.vmax[j] else limited_a).append(names[j])
            else:
                q = lj
                new_vel[j] = vel[j]
                if abs(error) > 1e-12:
                    any_limited = True
                    too_fast_v.append(names[j])
            out[j] = q
            if abs(g - q) > SOFT_START_DONE:
                all_close = False
        actions += [f"clamped_position:{n}" for n in clamped_pos + outside_pos]
        actions += [f"clamped_velocity:{n}" for n in too_fast_v]
        actions += [f"clamped_acceleration:{n}" for n in limited_a]
        if self.soft_start and (not any_limited or all_close):
            self.soft_start = False
        self.last, self.vel, self.prev = out, new_vel, goals
        return out, tuple(actions)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_filter_matches_the_previous_implementation_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    config = SafetyConfig()
    f = SafetyFilter(GEN3, config)
    f.arm(np.array(GEN3.home), 0.0)
    oracle = OracleFollow(f)
    now = t_last = 0.0
    q = np.array(GEN3.home)
    lo, hi = GEN3.limits()
    kinds = {"flags": 0}
    for _ in range(6000):
        r = rng.random()
        if r < 0.6:  # smooth motion
            q = q + rng.normal(0.0, 0.004, 7)
        elif r < 0.75:  # a jump, sometimes far outside the limits or across +-pi on continuous joints
            q = rng.uniform(lo - 1.0, hi + 1.0) if rng.random() < 0.5 else q + rng.normal(0.0, 1.0, 7)
        elif r < 0.8:
            q = np.where(rng.random(7) < 0.5, q + 2 * np.pi * rng.integers(-2, 3, 7), q)
        dt = float(rng.choice([0.0, 1e-10, 0.001, 0.005, 0.02, 0.2]))
        now += dt
        if rng.random() < 0.01:  # a hold (the watchdog or a refusal) resets the ramp
            f._hold()
            oracle.hold()
            continue
        real_dt = now - t_last  # as the filter computes it (not `dt`: `now` accumulates rounding)
        t_last = now
        step = min(max(real_dt, 0.0), config.max_dt)
        if step < 1e-9:
            step = 0.0
        expect_q, expect_actions = oracle.follow(q.tolist(), step, real_dt > config.max_dt)
        result = f.filter(q, now)
        assert result.accepted
        assert result.q.tolist() == expect_q  # bit for bit
        assert result.actions == expect_actions
        kinds["flags"] += bool([a for a in result.actions if a != "soft_start"])
    assert kinds["flags"] > 500  # the streams did exercise the clamps


def test_compiled_kernel_equals_its_source_interpreted():
    rng = np.random.default_rng(5)
    f = SafetyFilter(GEN3)
    py = interpreted(safety_kernel.follow)
    for _ in range(500):
        state = np.stack([rng.uniform(f.lower, f.upper), rng.normal(0, 0.5, 7), rng.uniform(f.lower, f.upper)])
        target = rng.uniform(f.lower - 1, f.upper + 1) + 2 * np.pi * rng.integers(-1, 2, 7)
        dt = float(rng.choice([0.0, 0.004, 0.05]))
        has_prev = bool(rng.random() < 0.7)
        a, b = state.copy(), state.copy()
        args = (f._limits, f._continuous, dt, SOFT_START_DONE)
        qa, fa, sa = safety_kernel.follow(target, a, has_prev, *args)
        qb, fb, sb = py(target, b, has_prev, *args)
        assert qa.tolist() == qb.tolist() and fa.tolist() == fb.tolist() and sa == sb
        assert a.tolist() == b.tolist()


def test_step_keeps_the_clock_even_when_it_refuses():
    """Refusals still count as targets for the watchdog; a non-finite time counts as no time."""
    f = SafetyFilter(GEN3)
    f.arm(np.array(GEN3.home), 1.0)
    held = f.filter(np.full(7, np.nan), 1.5)
    assert not held.accepted and held.actions == ("refused_nonfinite",)
    assert f._clock.tolist() == [1.5, 1.5]
    assert f.filter([0.0] * 6, 1.6).actions == ("refused_shape",)  # a list: converted, then refused
    assert f.filter(np.zeros((7, 1)), 1.7).actions == ("refused_shape",)
    assert f.filter(np.zeros(14)[::2], 1.8).accepted  # a strided view is converted, not misread
    assert f._clock.tolist() == [1.8, 1.8]
    before = f.last_command
    assert f.filter(np.array(GEN3.home) + 0.1, float("nan")).q.tolist() == before.tolist()  # no time: no motion
    assert f._clock.tolist() == [1.8, 1.8]
    f.estop()
    assert f.filter(np.array(GEN3.home), 2.0).actions == ("refused_estop",)
    assert f._clock.tolist() == [2.0, 2.0]


def test_all_finite():
    assert safety_kernel.all_finite(np.zeros(7))
    for bad in (np.nan, np.inf, -np.inf):
        x = np.zeros(7)
        x[3] = bad
        assert not safety_kernel.all_finite(x)
