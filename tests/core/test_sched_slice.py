"""The control path's scheduler slice: asked for without privilege, kept to the thread that asked, reported."""

from __future__ import annotations

import os
import threading

import httpx
import pytest

from app.core import sched_slice, thread_priority


def _in_thread(fn):
    """`fn()`'s result, run on a new thread (each test's slice changes stay on a thread of its own)."""
    out: list = []
    errors: list = []

    def run() -> None:
        try:
            out.append(fn())
        except BaseException as exc:  # noqa: BLE001 - re-raised on the test's thread
            errors.append(exc)

    t = threading.Thread(target=run)
    t.start()
    t.join(10)
    if errors:
        raise errors[0]
    return out[0]


def _supported() -> bool:
    return _in_thread(lambda: sched_slice.request(300_000).custom)


needs_custom_slices = pytest.mark.skipif(not _supported(), reason="custom scheduler slices need Linux 6.12+")


@needs_custom_slices
def test_a_thread_gets_the_slice_it_asks_for_within_the_kernels_range_and_back_to_the_default():
    def run() -> tuple:
        default = sched_slice.current()
        got = sched_slice.request(200_000)
        shortest = sched_slice.request(10_000)  # below the kernel's 0.1 ms: clamped to it
        back = sched_slice.request(0)
        return default, got, shortest, back

    default, got, shortest, back = _in_thread(run)
    assert got == sched_slice.Slice(200_000, True)
    assert shortest == sched_slice.Slice(sched_slice.MIN_SLICE_NS, True)
    assert back.ns == default.ns and back.ns > 200_000 and not back.custom


@needs_custom_slices
def test_the_slice_keeps_the_threads_nice_value_and_what_the_thread_starts_has_the_default():
    def run() -> tuple:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 4)  # Linux: this thread's nice value
        default = sched_slice.current().ns
        got = sched_slice.request(200_000)
        nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        child = _in_thread(sched_slice.current)
        return default, got, nice, child

    default, got, nice, child = _in_thread(run)
    assert got.custom and nice == 4
    assert child.ns == default and child.ns != 200_000  # SCHED_RESET_ON_FORK: children start at the default


def test_a_real_time_thread_is_left_as_it_is():
    def run() -> tuple:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (OSError, PermissionError):
            return None
        got = sched_slice.request(200_000)
        return got, os.sched_getscheduler(0)

    result = _in_thread(run)
    if result is None:
        pytest.skip("SCHED_FIFO needs root or CAP_SYS_NICE here")
    got, policy = result
    assert not got.custom and got.ns is None and "real-time" in got.detail
    assert policy == os.SCHED_FIFO


@needs_custom_slices
def test_followers_take_the_granted_slice_from_the_grant_or_their_start_and_the_default_after():
    entered, leave = threading.Event(), threading.Event()
    seen: dict[str, int | None] = {}

    def follower() -> None:
        with thread_priority.following():
            seen["before the grant"] = sched_slice.current().ns
            entered.set()
            leave.wait(10)
            seen["granted"] = sched_slice.current().ns
        seen["after leaving"] = sched_slice.current().ns

    default = _in_thread(lambda: sched_slice.current().ns)
    t = threading.Thread(target=follower)
    t.start()
    try:
        assert entered.wait(10)
        thread_priority.grant_slice(250_000)
        late = _in_thread(lambda: _follow(lambda: sched_slice.current().ns))
        leave.set()
        t.join(10)
    finally:
        thread_priority.grant_slice(0)
    assert seen == {"before the grant": default, "granted": 250_000, "after leaving": default}
    assert late == 250_000  # a follower that starts after the grant takes it on entering


def _follow(fn):
    with thread_priority.following():
        return fn()


@needs_custom_slices
def test_the_service_asks_for_its_slice_by_default_and_reports_it_in_health(tmp_path):
    from app.core.config import Settings
    from tests.live import run_server, server_settings
    from tests.recording.bundles import ensure_bundle

    default_us = Settings.model_fields["control_slice_us"].default
    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path)) as live:
        health = httpx.get(live.http_url + "/api/health").json()
        assert health["control_slice"] == {"slice_us": float(default_us), "custom": True, "detail": ""}
        driver = next(t for t in threading.enumerate() if t.name == "SimGen3-control")
        assert sched_slice.current(driver.native_id).ns == default_us * 1000  # the arm's thread follows it
    assert sched_slice.current(driver.native_id).ns != default_us * 1000 or not driver.is_alive()  # given back
    with run_server(server_settings(tmp_path, control_slice_us=0)) as live:
        assert httpx.get(live.http_url + "/api/health").json()["control_slice"] is None
