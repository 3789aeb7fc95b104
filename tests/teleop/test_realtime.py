"""`--realtime`: the control path's thread raised as far as permitted, nothing else raised with it, and a
refusal is one warning, not a failure."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading

import pytest

from app.core import realtime, thread_priority

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")


def _in_thread(fn):
    out = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(10)
    return out[0]


def _policy(tid: int) -> tuple[int, int]:
    return os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_getparam(tid).sched_priority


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
            assert {k: health["realtime"][k] for k in ("policy", "value", "detail")} == {
                "policy": "fifo", "value": realtime.FIFO_PRIORITY, "detail": ""}
            # the simulated arm's thread (the control path waits on its lock) runs raised with the loop's
            assert "SimGen3-control" in health["realtime"]["threads"]
            driver = next(t for t in threading.enumerate() if t.name == "SimGen3-control")
            assert _policy(driver.native_id) == (os.SCHED_FIFO, realtime.FIFO_PRIORITY)
        driver = next(t for t in threading.enumerate() if t.name == "SimGen3-control")
    assert not driver.is_alive() or _policy(driver.native_id)[0] == os.SCHED_OTHER  # revoked with the service
    assert thread_priority.followers() == [] or "SimGen3-control" not in thread_priority.followers()
    with run_server(server_settings(tmp_path)) as live:
        assert httpx.get(live.http_url + "/api/health").json()["realtime"] is None


def test_followers_run_at_the_granted_priority_from_the_grant_or_their_start_and_ordinary_after():
    if not _granted_fifo():
        pytest.skip("SCHED_FIFO is not permitted here")
    entered, go, leave, seen = threading.Event(), threading.Event(), threading.Event(), {}

    def early():  # follows from before the grant
        with thread_priority.following():
            entered.set()
            go.wait(10)
            seen["early"] = _policy(0)
            seen["its_thread"] = _in_thread(lambda: _policy(0))  # what a follower starts is ordinary
            leave.wait(10)
        seen["left"] = _policy(0)

    def late():
        with thread_priority.following():
            seen["late"] = _policy(0)
            seen["names"] = thread_priority.followers()

    first = threading.Thread(target=early, name="early-follower")
    first.start()
    entered.wait(10)
    assert _policy(first.native_id)[0] == os.SCHED_OTHER  # nothing granted yet
    try:
        thread_priority.grant("fifo", realtime.FIFO_PRIORITY)
        go.set()
        second = threading.Thread(target=thread_priority.followed(late), name="late-follower")
        second.start()
        second.join(10)
        assert seen["late"] == (os.SCHED_FIFO, realtime.FIFO_PRIORITY)
        assert "early-follower" in seen["names"] and "late-follower" in seen["names"]
        leave.set()
        first.join(10)
        assert seen["early"] == (os.SCHED_FIFO, realtime.FIFO_PRIORITY)
        assert seen["its_thread"][0] == os.SCHED_OTHER and seen["left"][0] == os.SCHED_OTHER
        assert thread_priority.followers() == []
        assert _policy(0)[0] == os.SCHED_OTHER  # the granting thread itself was never touched
    finally:
        thread_priority.revoke()
        go.set()
        leave.set()


def test_revoke_returns_the_followers_to_ordinary_priority():
    if not _granted_fifo():
        pytest.skip("SCHED_FIFO is not permitted here")
    inside, done, seen = threading.Event(), threading.Event(), {}

    def follower():
        with thread_priority.following():
            inside.set()
            done.wait(10)
            seen["after_revoke"] = _policy(0)

    t = threading.Thread(target=follower)
    try:
        thread_priority.grant("fifo", realtime.FIFO_PRIORITY)
        t.start()
        inside.wait(10)
        assert _policy(t.native_id) == (os.SCHED_FIFO, realtime.FIFO_PRIORITY)
        thread_priority.revoke()
        done.set()
        t.join(10)
        assert seen["after_revoke"][0] == os.SCHED_OTHER
    finally:
        thread_priority.revoke()
        done.set()
