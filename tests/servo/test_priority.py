"""The servo loop's process asks for real-time priority at start, as ros2_control's controller_manager does: where
it is granted its threads run at SCHED_FIFO (the worker that builds a new workcell does not); where it is refused
it runs at ordinary priority and says so once, in the log, in health and in the console; `--no-realtime` never
asks."""

from __future__ import annotations

import os
import threading

import httpx
import pytest

from app.console.panel_actions import PanelActions
from app.core import realtime

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling API")


def _policies(pid: int) -> dict[int, int]:
    """Each thread of `pid`: its scheduling policy."""
    reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
    return {int(t): os.sched_getscheduler(int(t)) & ~reset for t in os.listdir(f"/proc/{pid}/task")}


def _may_fifo() -> bool:
    out = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            out.append(True)
        except PermissionError:
            out.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return out[0]


def test_the_loop_runs_at_the_priority_it_reports(make_server):
    with make_server() as live:
        health = httpx.get(live.http_url + "/api/health").json()
        pid = health["servo"]["pid"]
        policies = _policies(pid)
        status_md = PanelActions(live.service).state().status_md
    granted = health["realtime"]["policy"]
    if _may_fifo():  # root, CAP_SYS_NICE or an RLIMIT_RTPRIO: granted
        assert granted == "fifo" and health["realtime"]["value"] == realtime.FIFO_PRIORITY
        assert policies[pid] == os.SCHED_FIFO  # the tick's thread
        assert list(policies.values()).count(os.SCHED_OTHER) >= 1  # the workcell builder is not raised
        assert "priority" not in status_md
    else:
        assert granted in ("nice", "normal") and health["realtime"]["detail"]
        assert policies[pid] == os.SCHED_OTHER
        assert f"servo loop at {granted} priority" in status_md


def test_no_realtime_never_asks(make_server):
    with make_server(realtime=False) as live:
        health = httpx.get(live.http_url + "/api/health").json()
        policies = _policies(health["servo"]["pid"])
        status_md = PanelActions(live.service).state().status_md
    assert health["realtime"] == {"policy": "normal", "value": 0, "detail": "--no-realtime"}
    assert set(policies.values()) == {os.SCHED_OTHER}
    assert "servo loop at normal priority (--no-realtime)" in status_md


def test_refused_priority_falls_back_to_nice_then_ordinary_and_says_why(monkeypatch):
    def refuse(*args):
        raise PermissionError("Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", refuse)
    got = realtime.raise_process()
    assert got.policy == "normal" and "SCHED_FIFO refused" in got.detail and "RLIMIT_RTPRIO" in got.detail
    calls = []
    monkeypatch.setattr(os, "setpriority", lambda *a: calls.append(a))
    got = realtime.raise_process()
    assert got.policy == "nice" and got.value == realtime.NICE_VALUE and calls
