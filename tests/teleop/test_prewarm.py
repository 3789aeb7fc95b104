"""The prewarmer: rehearsing the hot path changes nothing the robot or a subscriber sees, and it runs once per
gap, before the next frame is due, only while a stream of 500 Hz or slower is on."""

from __future__ import annotations

import asyncio
import time
from collections import deque

import httpx
import numpy as np
import pytest
import websockets
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.robots.workcell import Box, Pose, Scene, default_scene
from app.teleop.prewarm import LEAD_S, Prewarmer, period_of
from tests.live import server_settings
from tests.teleop.helpers import frame, recv_json, wave

#: Target fields that depend on when the simulated arm's own thread last stepped, not on the frames.
MEASURED = ("latency_us", "q_measured", "dq_measured", "tau", "tool_measured", "contacts")


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    """Two services from the same settings, started on a loop that is then left idle (no watchdog runs):
    frames are fed by hand, the same to both; one rehearses between them."""
    from app.teleop.service import TeleopService

    loop = asyncio.new_event_loop()
    services = []
    for name in ("rehearsing", "plain"):
        service = TeleopService(server_settings(tmp_path_factory.mktemp(name), prewarm=False))
        loop.run_until_complete(service.start())
        services.append(service)
    yield services
    for service in services:
        loop.run_until_complete(service.stop())
    loop.close()


def _state(service) -> list:
    """Everything a rehearsal could change by mistake: the filter's and the guard's state, the driver's target,
    what the service published and counted."""
    g = service.safety.collision
    s = service.safety
    return [s._state.copy(), s._clock.copy(), s._has_prev_goal, s._soft_start, s._holding, s._streaming,
            g.q_last.copy(), g.d_last.copy(), g.d_new.copy(), g.cond.copy(), g.info.copy(), g.frames.copy(),
            g.world.copy(), service.driver.read_state().q_target, service.live.snapshot, dict(service.counters),
            len(service.live.latency_us), len(service.live.events)]


def _same(a: list, b: list) -> bool:
    return all(np.array_equal(x, y) if isinstance(x, np.ndarray) else x is y or x == y for x, y in zip(a, b, strict=True))


angle = st.floats(-400.0, 400.0, allow_nan=False)
#: a frame's angles, the time since the previous frame (s), and the fractions of it after which rehearsals run
step = st.tuples(st.lists(angle, min_size=12, max_size=12), st.floats(0.0005, 0.08),
                 st.lists(st.floats(0.0, 1.0, exclude_max=True), max_size=3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(step, min_size=1, max_size=25))
def test_rehearsals_between_frames_change_no_target_and_no_state(twins, steps):
    rehearsing, plain = twins
    recv_ns = time.perf_counter_ns() + 10**10  # past the arming: both filters see the same first step
    for seq, (angles, dt, rehearsals) in enumerate(steps):
        for fraction in sorted(rehearsals):
            before = _state(rehearsing)
            rehearsing.rehearse(recv_ns * 1e-9 + fraction * dt)
            assert _same(before, _state(rehearsing))
        recv_ns += int(dt * 1e9)
        a = rehearsing.handle_values(seq, None, angles, recv_ns)
        b = plain.handle_values(seq, None, angles, recv_ns)
        assert {k: v for k, v in a.items() if k not in MEASURED} == {k: v for k, v in b.items() if k not in MEASURED}


def test_a_rehearsal_runs_on_the_new_scene_after_a_swap_and_not_when_stopped_or_demonstrating(twins):
    service, _ = twins
    service.handle_values(0, None, wave(0), time.perf_counter_ns() + 2 * 10**10)
    assert service.rehearse()
    scene = Scene(objects=[*default_scene().objects,
                           Box(name="crate", shape="box", pose=Pose(xyz=(0.5, 0.3, 0.1)), size=(0.2, 0.2, 0.2))])
    service.set_scene(scene)  # more entries: the guard's rehearsal arrays follow the scene
    before = _state(service)
    assert service.rehearse() and _same(before, _state(service))
    service.mode = "demonstration"
    assert not service.rehearse()
    service.mode = "teleop"
    service.set_scene(default_scene())


def test_period_is_the_median_interval():
    assert period_of([0.0, 0.005]) is None
    assert period_of([0.0, 0.005, 0.010, 0.016, 0.020]) == pytest.approx(0.005)


class _Clocked:
    """A prewarmer over hand-made frame times, stepped with explicit clock values."""

    def __init__(self, period: float, n: int = 10, **options) -> None:
        self.times: deque[float] = deque([i * period for i in range(n)], maxlen=120)
        self.calls = 0
        self.warmer = Prewarmer(self.times, self._rehearse, **options)

    def _rehearse(self) -> bool:
        self.calls += 1
        return True


def test_one_rehearsal_per_gap_lead_before_the_next_frame():
    c = _Clocked(0.005)
    last = c.times[-1]
    due = last + 0.005 - LEAD_S
    assert c.warmer.run_once(last + 0.001) == pytest.approx(due - (last + 0.001))  # sleeps until due
    assert c.calls == 0
    c.warmer.run_once(due)
    assert c.calls == 1
    assert c.warmer.run_once(due + 0.0002) > 0 and c.calls == 1  # this gap's is done
    c.times.append(last + 0.005)  # the frame comes
    c.warmer.run_once(last + 0.0051)
    assert c.calls == 1 and c.warmer.leads[-1] == pytest.approx(LEAD_S)
    c.warmer.run_once(last + 0.010 - LEAD_S)
    assert c.calls == 2 and c.warmer.rehearsals == 2 and c.warmer.overlaps == 0


def test_no_rehearsal_for_fast_streams_stopped_streams_or_a_late_wake():
    fast = _Clocked(0.001)  # 1 kHz: below the 2 ms minimum period
    fast.warmer.run_once(fast.times[-1] + 0.0005)
    assert fast.calls == 0 and fast.warmer.plan(fast.times[-1] + 0.0005) is None
    stopped = _Clocked(0.005)
    stopped.warmer.run_once(stopped.times[-1] + 2.0)  # past the hold: the stream stopped
    assert stopped.calls == 0
    late = _Clocked(0.005)
    late.warmer.run_once(late.times[-1] + 0.005 + 0.001)  # woke after the frame was due: it would only delay it
    assert late.calls == 0 and late.warmer.late == 1


def test_a_frame_arriving_during_a_rehearsal_counts_as_an_overlap():
    c = _Clocked(0.005)
    last = c.times[-1]
    c.warmer.run_once(last + 0.005 - LEAD_S)
    c.times.append(last + 0.005 - LEAD_S)  # the frame arrived the moment it started (before it ended)
    c.warmer.plan(last + 0.006)
    assert c.warmer.overlaps == 1


def test_a_streaming_server_rehearses_once_per_frame_gap_and_reports_it(make_server):
    with make_server() as live:
        assert httpx.get(f"{live.http_url}/api/health").json()["prewarm"]["rehearsals"] == 0

        async def stream() -> int:
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await recv_json(op)
                start = time.perf_counter()
                for seq in range(150):  # 100 Hz for 1.5 s, on an absolute schedule
                    await op.send(frame(seq, wave(seq)))
                    await asyncio.sleep(max(0.0, start + (seq + 1) * 0.01 - time.perf_counter()))
                n = 0
                while n < 150:
                    n += (await recv_json(robot))["type"] == "target"
                return n

        assert asyncio.run(asyncio.wait_for(stream(), 60)) == 150
        report = httpx.get(f"{live.http_url}/api/health").json()["prewarm"]
        # one per gap at most, and every gap planned: rehearsed, or counted late when the loop woke after its
        # frame was due (how many land in time is the latency bench's figure: on a contended host few do)
        assert report["rehearsals"] <= 150 and report["rehearsals"] + report["late"] >= 75
        assert report["rehearsals"] >= 10
        assert report["period_ms"] == pytest.approx(10.0, abs=2.0)
        # each rehearsal lies inside its gap, before the frame after it; where in the gap is the clocked tests'
        # check (test_one_rehearsal_per_gap_lead_before_the_next_frame): live, a starved client's late frames
        # stretch the measured lead (6.5 ms at 10 ms gaps in a contended CI run)
        assert 0 < report["lead_ms_p50"] < report["period_ms"] and report["late"] + report["rehearsals"] <= 150


def test_a_failing_rehearsal_is_counted_and_logged_once_and_the_frames_and_the_spin_go_on(make_server, caplog):
    with make_server(busy_poll=True) as live:
        calls = []

        def broken(now):  # a rehearsal that raises: what the busy poller and the prewarmer call it through
            calls.append(now)
            raise RuntimeError("rehearsal broke")

        live.service._rehearse = broken

        async def stream() -> list[int]:
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await recv_json(op)
                for seq in range(40):
                    await op.send(frame(seq, wave(seq)))
                    await asyncio.sleep(0.005)
                seqs: list[int] = []
                while len(seqs) < 40:
                    msg = await recv_json(robot)
                    if msg["type"] == "target":
                        seqs.append(msg["seq"])
                return seqs

        with caplog.at_level("ERROR", logger="embody.service"):
            assert asyncio.run(asyncio.wait_for(stream(), 60)) == list(range(40))
            health = httpx.get(f"{live.http_url}/api/health").json()
        assert len(calls) > 40  # the spinning loop kept calling it (every 0.5 ms)
        assert health["prewarm"]["rehearsal_errors"] > 40  # each one counted
        assert health["busy_poll"]["spinning"] is True and health["busy_poll"]["rehearsals"] == 0
        logged = [r for r in caplog.records if "rehearsal failed" in r.getMessage()]
        assert len(logged) == 1 and logged[0].exc_info is not None


def test_serve_has_the_flag_and_the_setting_defaults_on(tmp_path):
    import argparse

    from app.commands import register
    from app.core.config import Settings

    assert Settings().prewarm is True
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert parser.parse_args(["serve", "--no-prewarm"]).prewarm is False
    assert parser.parse_args(["serve"]).prewarm is None
