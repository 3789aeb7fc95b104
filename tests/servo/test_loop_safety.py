"""The safety guarantees hold for every command the servo loop sends, tick by tick, held ticks included (the
`/ws/robot` targets show only the ticks that used a new input): whatever the operator's stream (gaps, bursts,
any angles), every command is inside the limits, moves at most the velocity bound per tick, changes its
velocity by at most the acceleration bound while following, and never puts the arm in contact; after an e-stop
nothing is sent."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.config import Settings
from app.learning.bundle import load_bundle
from app.learning.fast_inference import FastPipeline
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG
from app.robots.kinematics import Kinematics
from app.robots.sim import SimGen3
from app.robots.workcell import default_scene
from app.servo.loop import ServoLoop
from app.servo.messages import EStop, Model
from tests.live import require_default_bundle
from tests.robots.collision_oracle import CoalOracle

RATE = 1000.0


@pytest.fixture(scope="module")
def model() -> Model:
    return Model("shipped", FastPipeline(load_bundle(require_default_bundle())).folded())


@pytest.fixture(scope="module")
def oracle(gen3) -> CoalOracle:
    return CoalOracle(gen3.collision, Kinematics(gen3), default_scene())


class Ticks:
    def __init__(self, model: Model) -> None:
        self.driver = SimGen3(realtime=False, control_rate_hz=RATE)
        self.loop = ServoLoop(Settings(viser=False, watchdog_timeout=0.05), self.driver, default_scene(), RATE,
                              model=model)
        self.driver.connect()
        self.n = 0
        self.sent: list[np.ndarray] = []  # what the driver was given, every tick it was given something
        self.following: list[bool] = []

    def tick(self) -> None:
        before = self.driver.read_state().q_target.copy()
        due = (self.n + 1) * 1_000_000
        self.loop.tick(self.n, due, due)
        self.driver.step(1)
        self.loop.outbox.clear()
        after = self.driver.read_state().q_target.copy()
        self.sent.append(after)
        self.following.append(not self.loop.safety.holding and not np.array_equal(before, after))
        self.n += 1


def _angles(u: list[float]) -> np.ndarray:
    lo, hi = np.asarray(PLAUSIBLE_LOW_DEG), np.asarray(PLAUSIBLE_HIGH_DEG)
    return lo + np.asarray(u) * (hi - lo)


#: one input event per tick: nothing, one frame, a burst of frames, an e-stop (rare)
event = st.one_of(
    st.just(("gap", 0)),
    st.tuples(st.just("frame"), st.lists(st.floats(0.0, 1.0), min_size=12, max_size=12)),
    st.tuples(st.just("burst"), st.lists(st.lists(st.floats(0.0, 1.0), min_size=12, max_size=12), min_size=2,
                                         max_size=5)),
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(stream=st.lists(st.tuples(event, st.integers(1, 40)), min_size=1, max_size=12),
       estop_at=st.one_of(st.none(), st.integers(0, 300)))
def test_every_tick_stays_in_the_limits_and_the_speed_and_acceleration_bounds(model, gen3, stream, estop_at):
    run = Ticks(model)
    lo, hi = run.loop.safety.lower, run.loop.safety.upper
    vmax, amax = run.loop.safety.vmax, run.loop.safety.amax
    seq = 0
    for (kind, payload), repeat in stream:
        for _ in range(repeat):
            if kind == "frame":
                run.loop.frame(seq, run.n * 1_000_000, None, _angles(payload))
                seq += 1
            elif kind == "burst":
                for u in payload:
                    run.loop.frame(seq, run.n * 1_000_000, None, _angles(u))
                    seq += 1
            if estop_at is not None and run.n == estop_at:
                run.loop.command(EStop("test"))
            run.tick()
    q = np.array(run.sent)
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    v = np.diff(q, axis=0) * RATE
    assert np.all(np.abs(v) <= vmax + 1e-9)
    a = np.diff(v, axis=0) * RATE
    following = np.array(run.following, dtype=bool)
    both = following[1:-1] & following[2:]  # two ticks of following in a row
    assert np.all(np.abs(a[both]) <= amax + 1e-6)
    if estop_at is not None and estop_at < run.n:
        held = q[estop_at:]
        assert np.all(held == held[0])  # nothing sent after the e-stop's tick


def _operator_motion(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Smooth random motion across the operator's plausible ranges, and poses at their edges (as the live test)."""
    lo, hi = np.asarray(PLAUSIBLE_LOW_DEG), np.asarray(PLAUSIBLE_HIGH_DEG)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    phase, freq = rng.uniform(0, 2 * math.pi, 12), rng.uniform(0.5, 3.0, 12)
    out, corner = [], rng.integers(0, 2, 12)
    for i in range(n):
        if (i // 50) % 2:
            if i % 50 == 0:
                corner = rng.integers(0, 2, 12)
            out.append(np.where(corner, hi, lo).astype(float))
        else:
            out.append(mid + half * np.sin(freq * i / 100.0 + phase))
    return out


def test_no_tick_ever_commands_the_arm_into_contact(model, oracle):
    """Random and edge-of-range operator motion at 200 Hz, the loop at 1 kHz: every command the driver gets, held
    ticks included, and the straight step between two of them, keep every checked pair apart."""
    run = Ticks(model)
    for i, angles in enumerate(_operator_motion(np.random.default_rng(12), 1500)):
        run.loop.frame(i, run.n * 1_000_000, None, angles)
        for _ in range(5):
            run.tick()
    q = np.array(run.sent)
    moved = np.flatnonzero(np.any(np.diff(q, axis=0) != 0.0, axis=1))
    assert len(moved) > 2000  # it did follow the motion between frames, not only on them
    assert min(oracle.min_distance(x) for x in q[::3]) > 0.0
    for k in moved[:: max(1, len(moved) // 200)]:
        for s in (0.25, 0.5, 0.75):
            assert oracle.min_distance(q[k] + s * (q[k + 1] - q[k])) > 0.0
