"""`--realtime`: the control path's thread raised as far as permitted, nothing else raised with it, and a
refusal is one warning, not a failure."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading

import pytest

from app.teleop import realtime

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")


def _in_thread(fn):
    out = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(10)
    return out[0]


def _granted_fifo() -> bool:
    try:
        return _in_thread(lambda: (os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1)), True)[1])
    except PermissionError:
        return False


def test_the_raised_thread_alone_runs_raised_and_what_it_starts_does_not():
    def scenario():
        got = realtime.raise_priority()
        now = realtime.current()
        child_thread = _in_thread(realtime.current)
        child_process = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0), "
                                        "os.getpriority(os.PRIO_PROCESS, 0))"],
                                       capture_output=True, text=True, check=True).stdout.split()
        return got, now, child_thread, child_process

    got, now, child_thread, child_process = _in_thread(scenario)
    assert got.policy in ("fifo", "nice", "normal")
    if _granted_fifo():
        assert got.policy == "fifo" and now.policy == "fifo" and now.value == realtime.FIFO_PRIORITY
    assert child_thread.policy == "normal" and child_thread.value == 0  # SCHED_RESET_ON_FORK
    assert child_process == [str(os.SCHED_OTHER), "0"]
    assert realtime.current().policy == "normal"  # this test's own thread was never touched


def test_refused_permissions_give_one_warning_and_ordinary_priority(monkeypatch, caplog):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", refuse)
    with caplog.at_level(logging.WARNING, logger="embody.realtime"):
        got = realtime.raise_priority()
    assert got.policy == "normal" and "refused" in got.detail
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "CAP_SYS_NICE" in warnings[0].getMessage()


def test_fifo_refused_falls_back_to_a_negative_nice(monkeypatch):
    calls = []

    def refuse_fifo(pid, policy, param):
        if policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_FIFO:
            raise PermissionError(1, "Operation not permitted")
        calls.append(policy)

    monkeypatch.setattr(os, "sched_setscheduler", refuse_fifo)
    monkeypatch.setattr(os, "setpriority", lambda which, who, value: calls.append(("nice", value)))
    got = realtime.raise_priority()
    assert got.policy == "nice" and got.value == realtime.NICE_VALUE
    assert ("nice", realtime.NICE_VALUE) in calls and os.SCHED_OTHER | os.SCHED_RESET_ON_FORK in calls


def test_the_service_reports_its_priority_in_health(tmp_path):
    import httpx

    from tests.live import run_server, server_settings
    from tests.recording.bundles import ensure_bundle

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path, realtime=True)) as live:
        health = httpx.get(live.http_url + "/api/health").json()
        assert health["realtime"]["policy"] in ("fifo", "nice", "normal")
        if _granted_fifo():
            assert health["realtime"] == {"policy": "fifo", "value": realtime.FIFO_PRIORITY, "detail": ""}
    with run_server(server_settings(tmp_path)) as live:
        assert httpx.get(live.http_url + "/api/health").json()["realtime"] is None
