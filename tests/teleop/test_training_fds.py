"""Finished training jobs hold no file descriptor: each job's pipe, sentinel and launch pipe are closed once its
child has ended, for jobs run one after another and for jobs that overlap (one warm-up job, two at once, one
more after them: four real jobs, the fewest that still catch descriptors kept per job or per overlap)."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from app.learning.operator_dataset import OperatorDataset, save_operator_dataset
from app.teleop.training import TrainingManager
from tests.learning.synthetic import operator_pairs
from tests.live import require_default_bundle
from tests.waiting import wait_until


def _open_fds() -> dict[int, str]:
    """This process's descriptors and what each points to (`/proc/self/fd`)."""
    fds = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            fds[int(name)] = os.readlink(f"/proc/self/fd/{name}")
        except FileNotFoundError:  # the listing's own descriptor, closed by now
            pass
    return fds


def _run(manager: TrainingManager, spec: dict, n: int, *, overlapping: bool, timeout: float = 240.0) -> list:
    """Run `n` jobs (all started at once, or each after the last has finished); their final states."""
    def wait(ids: list[str]) -> None:
        wait_until(lambda: not any(manager.get(i).state in ("queued", "running") for i in ids), timeout,
                   interval=0.05, what="the training jobs to end")

    ids: list[str] = []
    for _ in range(n):
        ids.append(manager.start({**spec, "seed": len(manager.jobs)}).id)  # a bundle of its own each
        if not overlapping:
            wait(ids[-1:])
    wait(ids)
    return [manager.get(i) for i in ids]


@pytest.fixture
def manager_and_spec(tmp_path, monkeypatch):
    """A manager with the shipped bundle to start from, and the cheapest real job: a 1-step mapper fine-tune on
    a small synthetic pairs file (the base pairs, in a data folder of the test's own)."""
    data = tmp_path / "data"
    data.mkdir()
    p = operator_pairs(300, seed=7)
    n = len(p["angles"])
    save_operator_dataset(OperatorDataset(angles=p["angles"], windows=p["windows"],
                                          latent=np.full((n, 10), np.nan, np.float32), q=np.zeros((n, 7), np.float32),
                                          action_id=np.zeros(n, np.int16), split=p["split"],
                                          t=np.zeros(n, np.float32), metadata={"profile": 1}),
                          data / "operator_profile1.safetensors")
    monkeypatch.setenv("EMBODY_DATA_DIR", str(data))  # the spawned children inherit it
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(require_default_bundle(), models / "default.safetensors")
    manager = TrainingManager(models)
    yield manager, {"kind": "mapper", "base_bundle": str(models / "default.safetensors"), "steps": 1, "seed": 0}
    manager.shutdown()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_finished_jobs_leave_no_descriptor_sequential_or_overlapping(manager_and_spec):
    manager, spec = manager_and_spec
    # The first job starts what every later one shares (the resource tracker's pipe, lazily opened files).
    [first] = _run(manager, spec, 1, overlapping=False)
    assert first.state == "succeeded", first.error
    before = _open_fds()

    overlapping = _run(manager, spec, 2, overlapping=True)
    assert [j.state for j in overlapping] == ["succeeded"] * 2, [j.error for j in overlapping]
    after_overlapping = _open_fds()
    left = {fd: what for fd, what in after_overlapping.items() if fd not in before}
    assert not left, f"2 overlapping jobs left {len(left)} descriptors open: {left}"

    [sequential] = _run(manager, spec, 1, overlapping=False)
    assert sequential.state == "succeeded", sequential.error
    left = {fd: what for fd, what in _open_fds().items() if fd not in before}
    assert not left, f"one more job, after the others, left {len(left)} descriptors open: {left}"
    assert len({j.bundle_id for j in [first, *overlapping, sequential]}) == 4  # four real bundles, one per job
    assert not manager._runs, "a finished job's process is still held"
