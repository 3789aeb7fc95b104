"""The operator socket's session rules without a socket: who drives, takeover, the rate limit, refusals."""

from __future__ import annotations

import time

from app.teleop.live_state import LiveState
from app.teleop.operator_session import OperatorSession
from app.teleop.operator_slot import OperatorSlot


def _session(rate_hz: float = 100.0) -> tuple[OperatorSession, list[tuple[str, str]]]:
    events: list[tuple[str, str]] = []
    counters = {"errors": 0}
    session = OperatorSession(OperatorSlot(), LiveState(), counters,
                              lambda kind, detail, **extra: events.append((kind, detail)), rate_hz)
    return session, events


def test_the_first_connection_drives_a_second_is_refused_until_it_takes_over():
    session, events = _session()
    first, driving = session.open("ws1", "first")
    second, second_drives = session.open("ws2", "second")
    assert driving and not second_drives and session.live.source.name == "first"
    assert "another operator (first) is driving" in session.busy_detail()
    assert session.admit(second, time.perf_counter_ns()).startswith("you are not the active operator")
    assert session.hello(second, takeover=False, name=None).result == "refused"
    outcome = session.hello(second, takeover=True, name="second")
    assert outcome.result == "took_over" and outcome.previous is first.conn
    now = time.perf_counter_ns()
    assert session.admit(second, now) is None and session.admit(first, now) is not None
    session.close(first)  # the replaced one leaving changes nothing
    assert session.live.source.connected and session.live.source.name == "second"
    session.close(second)
    assert not session.live.source.connected
    assert [e[1] for e in events] == ["operator first connected", "operator second took over from first",
                                      "operator second disconnected"]


def test_frames_beyond_the_rate_are_refused_after_the_burst_and_pass_again_later():
    session, _ = _session(rate_hz=100.0)
    link, _ = session.open("ws", "op")
    t0 = link.limiter.t
    start_ns = int(t0 * 1e9)
    answers = [session.admit(link, start_ns) for _ in range(12)]
    assert answers[:10] == [None] * 10  # the burst: a tenth of a second, at least 10 frames
    assert answers[10] == "flood: more than 100 frames/s; frame dropped"
    assert session.admit(link, start_ns + 20_000_000) is None  # 20 ms later: two frames' worth refilled


def test_a_refusal_is_counted_where_health_and_the_console_read_it():
    session, _ = _session()
    session.refused("not valid JSON")
    session.refused("flood")
    assert session.counters["errors"] == 2 and session.live.source.errors == 2
    assert session.live.source.last_error == "flood"
