"""The safety filter: no input sequence, however wild, makes a command leave the band or exceed the speed bound.

Property-based (hypothesis) for the bounds; example-based for the latch, the watchdog, soft start and reset.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.robots.description import get_robot
from app.robots.safety import SafetyConfig, SafetyFilter
from tests.hypothesis_profiles import examples

GEN3 = get_robot("gen3")
DOF = GEN3.dof
LO, HI = GEN3.limits()
VMAX = np.array(GEN3.velocity_limits)
AMAX = np.array(GEN3.acceleration_limits)
CONFIG = SafetyConfig()
BAND_LO, BAND_HI = LO + CONFIG.position_margin, HI - CONFIG.position_margin

wild_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),  # anything a float can be, NaN and inf included
    st.floats(-1e6, 1e6),
    st.floats(-10.0, 10.0),
)
# a joint vector: wild per joint, near the current command, or a wrong shape
target = st.one_of(
    st.lists(wild_float, min_size=DOF, max_size=DOF),
    st.lists(st.floats(-4.0, 4.0), min_size=DOF, max_size=DOF),
    st.lists(st.floats(-10.0, 10.0), min_size=0, max_size=10),
    st.just("not a vector"),
    st.just([[0.0] * DOF]),
)
step_dt = st.one_of(st.just(0.0), st.floats(0.0, 1e-6), st.floats(0.0, 0.1), st.floats(0.0, 1e4))
event = st.one_of(
    st.tuples(st.just("target"), target, step_dt),
    st.tuples(st.just("target"), target, step_dt),
    st.tuples(st.just("hold_on"), target, st.floats(0.001, 0.06)),  # one target, many steps: reaches vmax
    st.tuples(st.just("watchdog"), st.none(), step_dt),
    st.tuples(st.just("estop"), st.none(), st.just(0.0)),
    st.tuples(st.just("reset"), st.none(), step_dt),
)
PROPERTY = settings(max_examples=examples(200), deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _armed(now: float = 0.0, q: np.ndarray | None = None, config: SafetyConfig = CONFIG) -> SafetyFilter:
    f = SafetyFilter(GEN3, config)
    f.arm(np.array(GEN3.home) if q is None else q, now)
    return f


@PROPERTY
@given(events=st.lists(event, min_size=1, max_size=60),
       start=st.lists(st.floats(-8.0, 8.0), min_size=DOF, max_size=DOF))
def test_no_sequence_makes_a_command_leave_the_band_or_exceed_the_speed_bound(events, start):
    f = _armed(0.0, np.array(start))
    now, last_call, previous = 0.0, 0.0, f.last_command
    assert np.all(previous >= BAND_LO) and np.all(previous <= BAND_HI)
    expanded = []
    for kind, value, dt in events:
        expanded += [("target", value, dt)] * 80 if kind == "hold_on" else [(kind, value, dt)]
    for kind, value, dt in expanded:
        now += dt
        if kind == "target":
            result = f.filter(value, now)
            q = result.q
            allowed = VMAX * min(now - last_call, CONFIG.max_dt) + 1e-9
            last_call = now
        elif kind == "watchdog":
            held = f.watchdog(now)
            if held is None:
                continue
            q, allowed = held.q, np.zeros(DOF) + 1e-12  # a hold never moves
            assert held.actions == ("watchdog_hold",) and not held.accepted
        elif kind == "estop":
            f.estop()
            q, allowed = f.last_command, np.zeros(DOF) + 1e-12
        else:  # a reset re-arms from the measured pose (the last command here: the arm followed it)
            f.reset(previous, now)
            last_call = now
            q, allowed = f.last_command, np.zeros(DOF) + 1e-12
        assert q.shape == (DOF,) and np.all(np.isfinite(q))
        assert np.all(q >= BAND_LO) and np.all(q <= BAND_HI), q
        assert np.all(np.abs(q - previous) <= allowed), (q - previous, allowed)
        previous = q


@PROPERTY
@given(steps=st.lists(st.tuples(st.lists(st.floats(-1.0, 1.0), min_size=DOF, max_size=DOF),
                                st.floats(0.002, 0.05)), min_size=2, max_size=60))
def test_implied_velocity_changes_by_at_most_amax_dt_while_following(steps):
    f = _armed(0.0)
    now, previous, v_prev = 0.0, f.last_command, np.zeros(DOF)
    for offset, dt in steps:
        now += dt
        result = f.filter(np.array(GEN3.home) + np.array(offset), now)
        assert result.accepted
        v = (result.q - previous) / dt
        if not any(a.startswith("clamped_position") for a in result.actions):
            assert np.all(np.abs(v - v_prev) <= AMAX * dt + 1e-9 / dt + 1e-9), (v - v_prev, AMAX * dt)
        assert np.all(np.abs(v) <= VMAX + 1e-9 / dt)
        previous, v_prev = result.q, v


@pytest.mark.parametrize("bad", [[np.nan] * DOF, [0, 0, np.inf, 0, 0, 0, 0], [-np.inf] * DOF])
def test_nonfinite_target_is_refused_and_the_last_command_held(bad):
    f = _armed(0.0)
    good = f.filter(np.array(GEN3.home) + 0.001, 0.01)
    result = f.filter(bad, 0.02)
    assert result.actions == ("refused_nonfinite",) and not result.accepted
    assert np.array_equal(result.q, good.q) and f.holding


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((1, DOF)), "seven", None, {"q": 1}])
def test_wrong_shape_is_refused(bad):
    f = _armed(0.0)
    result = f.filter(bad, 0.01)
    assert result.actions == ("refused_shape",) and not result.accepted
    assert np.array_equal(result.q, f.last_command)


def test_unarmed_filter_refuses_everything():
    f = SafetyFilter(GEN3)
    result = f.filter(np.array(GEN3.home), 0.0)
    assert result.actions == ("refused_unarmed",) and not result.accepted and not f.armed


def test_position_clamp_keeps_the_margin_and_names_the_joint():
    f = _armed(0.0)
    goal = np.array(GEN3.home)
    goal[1] = 10.0  # joint_2 limit 2.41 rad
    for k in range(1, 400):
        result = f.filter(goal, k * 0.02)
    assert result.q[1] == pytest.approx(2.41 - 0.035, abs=1e-12)
    assert "clamped_position:joint_2" in result.actions


def test_velocity_clamp_per_step_and_the_action_names_the_joint():
    f = _armed(0.0)
    f.filter(np.array(GEN3.home), 0.01)  # at rest on the home pose, soft start done
    goal = np.array(GEN3.home)
    goal[3] += 1.0
    qs = [f.filter(goal, 0.01 + 0.02 * k).q[3] for k in range(1, 80)]
    steps = np.diff([GEN3.home[3], *qs])
    assert np.max(np.abs(steps)) == pytest.approx(0.8727 * 0.02, rel=1e-9)  # reaches, never passes, vmax*dt
    assert qs[-1] == pytest.approx(goal[3], abs=1e-12)  # arrives
    assert np.all(np.array(qs) <= goal[3] + 1e-12)  # brakes in time: no overshoot
    f2 = _armed(0.0)
    assert "clamped_velocity:joint_4" in f2.filter(goal, 0.02).actions


def test_max_dt_bounds_the_step_after_a_long_pause():
    f = _armed(0.0)
    goal = np.array(GEN3.home) + 1.0
    for k in range(1, 30):
        f.filter(goal, 0.02 * k)
    before = f.last_command
    after = f.filter(goal, 100.0).q  # 99 s later: the clamps allow for max_dt only
    assert np.all(np.abs(after - before) <= VMAX * 0.05 + 1e-12)


def test_smooth_target_passes_unchanged_once_soft_start_is_over():
    f = _armed(0.0)
    home = np.array(GEN3.home)
    results = []
    for k in range(1, 200):
        t = 0.02 * k
        goal = home + 0.3 * np.sin(0.8 * t) * np.array([1, 0.5, 0, -0.5, 1, 0, 0.2])
        results.append((f.filter(goal, t), goal))
    tail = results[50:]
    assert all(r.actions == () and np.array_equal(r.q, g) for r, g in tail)


def test_soft_start_ramps_from_rest_instead_of_jumping():
    f = _armed(0.0)
    home = np.array(GEN3.home)
    dt = 0.02
    first = f.filter(home + 1.0, dt)
    assert "soft_start" in first.actions and first.accepted
    assert np.all(np.abs(first.q - home) <= AMAX * dt**2 + 1e-12)  # from rest: one step of acceleration
    assert np.max(np.abs(first.q - home)) == pytest.approx(5.0 * dt**2)
    second = f.filter(home + 1.0, 2 * dt)
    assert np.all(np.abs(second.q - home) <= AMAX * dt**2 * 3 + 1e-12)  # v <= 2 a dt, so 1 + 2 steps of a dt^2
    k = 2
    while "soft_start" in f.filter(home + 1.0, (k + 1) * dt).actions:
        k += 1
        assert k < 200
    # the ramp label ends within SOFT_START_DONE of the target; the clamps then finish the approach
    from app.robots.safety import SOFT_START_DONE

    assert np.all(np.abs(f.last_command - (home + 1.0)) <= SOFT_START_DONE)
    for j in range(k + 1, k + 50):
        f.filter(home + 1.0, (j + 1) * dt)
    assert np.allclose(f.last_command, home + 1.0, atol=1e-12)


def test_watchdog_holds_after_200_ms_without_a_target_once_per_lapse():
    f = _armed(0.0)
    home = np.array(GEN3.home)
    assert f.watchdog(1.0) is None  # nothing was streaming yet: no lapse to report
    for k in range(1, 11):
        f.filter(home + 0.001 * k, 0.01 * k)
    last = f.last_command
    assert f.watchdog(0.1 + 0.19) is None
    held = f.watchdog(0.1 + 0.201)
    assert held is not None and held.actions == ("watchdog_hold",) and not held.accepted
    assert np.array_equal(held.q, last) and f.holding
    assert f.watchdog(0.1 + 0.5) is None  # once per lapse
    resumed = f.filter(home + 0.5, 0.7)
    assert "soft_start" in resumed.actions and not f.holding
    assert np.all(np.abs(resumed.q - last) <= AMAX * 0.05**2 + 1e-12)  # from rest again (dt capped at max_dt)


def test_estop_latches_until_reset_and_reset_soft_starts():
    f = _armed(0.0)
    home = np.array(GEN3.home)
    f.filter(home + 0.001, 0.01)
    f.estop()
    held = f.last_command
    for k, q in enumerate([home, home + 0.5, [np.nan] * DOF]):
        r = f.filter(q, 0.02 + 0.01 * k)
        assert r.actions == ("refused_estop",) and not r.accepted and np.array_equal(r.q, held)
    assert f.estopped and f.watchdog(10.0) is None
    f.arm(held, 1.0)  # arming again does not clear the latch
    assert f.estopped and f.filter(home, 1.01).actions == ("refused_estop",)
    measured = held + 0.01
    f.reset(measured, 2.0)
    assert not f.estopped and f.armed and np.allclose(f.last_command, measured)
    r = f.filter(home + 0.5, 2.02)
    assert r.accepted and "soft_start" in r.actions
    assert np.all(np.abs(r.q - measured) <= AMAX * 0.02**2 + 1e-12)


def test_continuous_joint_takes_the_short_way_across_pi():
    f = _armed(0.0)
    home = np.array(GEN3.home)  # joint_3 at +180 deg
    f.filter(home, 0.01)
    goal = home.copy()
    goal[2] = -np.pi + 0.05  # the same turn as pi + 0.05: 0.05 rad away, not 2 pi - 0.05
    r = f.filter(goal, 0.03)
    assert "unwrapped:joint_3" in r.actions
    assert r.q[2] > np.pi and r.q[2] - np.pi <= 0.8727 * 0.02 + 1e-12


def test_scales_shrink_the_clamps():
    f = _armed(0.0, config=SafetyConfig(velocity_scale=0.5, acceleration_scale=0.5))
    home = np.array(GEN3.home)
    assert np.max(np.abs(f.filter(home + 1, 0.02).q - home)) == pytest.approx(2.5 * 0.02**2)
    for k in range(2, 100):
        r = f.filter(home + 1, 0.02 * k)
    assert np.max(np.abs(np.diff([f.last_command, r.q], axis=0))) <= 0.5 * 0.8727 * 0.02 + 1e-12


def test_config_and_arm_reject_nonsense():
    with pytest.raises(ValueError, match="velocity_scale"):
        SafetyConfig(velocity_scale=0.0)
    with pytest.raises(ValueError, match="position_margin"):
        SafetyConfig(position_margin=-1.0)
    with pytest.raises(ValueError, match="leaves no range"):
        SafetyFilter(GEN3, SafetyConfig(position_margin=3.0))
    with pytest.raises(ValueError, match="finite"):
        SafetyFilter(GEN3).arm(np.full(DOF, np.nan), 0.0)
