"""`--cpu N`: the event loop runs on that CPU, training processes on the others; a CPU that is not ours is refused."""

from __future__ import annotations

import asyncio
import os

import pytest
from pydantic import ValidationError

from app.core.config import Settings
from tests.waiting import wait_until

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux-only")


def test_a_cpu_this_process_may_not_use_is_refused_with_the_ones_it_may():
    allowed = sorted(os.sched_getaffinity(0))
    with pytest.raises(ValidationError, match=rf"--cpu 4096: this process may run on CPUs \{allowed}"):
        Settings(cpu=4096)
    with pytest.raises(ValidationError):
        Settings(cpu=-1)


def test_the_loop_is_pinned_and_a_training_process_runs_on_the_other_cpus(make_server):
    allowed = os.sched_getaffinity(0)
    cpu = max(allowed)
    others = (allowed - {cpu}) or {cpu}
    with make_server(cpu=cpu) as live:
        service = live.service

        async def loop_affinity() -> set[int]:
            return os.sched_getaffinity(0)

        assert asyncio.run_coroutine_threadsafe(loop_affinity(), service._loop).result(10) == {cpu}
        assert os.sched_getaffinity(0) == allowed  # the test's own thread is left alone
        assert service.other_cpus == others and service.training.cpus == others

        job = service.training.start({"kind": "mapper", "base_bundle": str(service.active.path), "recordings": [],
                                      "include_base_pairs": True, "steps": 2000, "seed": 0})
        pid = service.training.pid(job.id)
        seen: list[set[int]] = [set()]

        def pinned() -> bool:
            try:
                seen.append(os.sched_getaffinity(pid))
            except ProcessLookupError:  # not started yet, or already gone
                pass
            return seen[-1] == others

        try:
            wait_until(pinned, 30, interval=0.05, what=f"the training job on CPUs {others}; last {seen[-1]}")
        finally:
            service.training.cancel(job.id)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to tell the loop's from the others")
def test_the_scenes_process_and_its_threads_run_on_the_other_cpus(make_server):
    pytest.importorskip("viser")
    allowed = os.sched_getaffinity(0)
    cpu = max(allowed)
    others = allowed - {cpu}
    with make_server(cpu=cpu, viser=True, viser_port=0) as live:
        console = live.app.state.console
        assert console.ready.wait(60), "the scene's process never answered"
        pid = console.process.pid
        threads = os.listdir(f"/proc/{pid}/task")
        assert len(threads) > 1  # Viser's server and the stats thread are up: each started after the process did
        assert {tid: os.sched_getaffinity(int(tid)) for tid in threads} == {tid: others for tid in threads}

        async def loop_affinity() -> set[int]:
            return os.sched_getaffinity(0)

        # starting it gave the loop's thread back its pin
        assert asyncio.run_coroutine_threadsafe(loop_affinity(), live.service._loop).result(10) == {cpu}


def test_a_training_process_runs_only_on_cpu_time_nothing_else_wants(make_server):
    with make_server() as live:
        service = live.service
        job = service.training.start({"kind": "mapper", "base_bundle": str(service.active.path), "recordings": [],
                                      "include_base_pairs": True, "steps": 2000, "seed": 0})
        pid = service.training.pid(job.id)
        def idle() -> bool:
            try:
                return os.sched_getscheduler(pid) == os.SCHED_IDLE  # not with the nice +10 the jobs ran at before
            except (ProcessLookupError, OSError):  # not started yet, or already gone
                return False

        try:
            wait_until(idle, 30, interval=0.05, what="the training job at SCHED_IDLE")
        finally:
            service.training.cancel(job.id)
        assert os.sched_getscheduler(0) != os.SCHED_IDLE  # the service's own process keeps its policy
