"""The training manager's job list stays bounded over a long session: every queued or running job and the newest
`keep_finished` finished ones are remembered, older finished records are forgotten as new ones finish."""

from __future__ import annotations

from pathlib import Path

from hypothesis import example, given, settings
from hypothesis import strategies as st

from app.learning.jobs import TrainingSpec
from app.teleop.training import KEEP_FINISHED, TrainingJob, TrainingManager, prune_finished
from tests.hypothesis_profiles import examples

SPEC = TrainingSpec(base_bundle=Path("base.safetensors"))
STATES = ("queued", "running", "succeeded", "failed", "cancelled")


def _job(i: int, state: str, finished: float | None) -> TrainingJob:
    return TrainingJob(id=f"j{i:04d}", kind="mapper", spec=SPEC, state=state, created=float(i), finished=finished)


@settings(max_examples=examples(200), deadline=None)
@given(st.lists(st.tuples(st.sampled_from(STATES), st.floats(0, 1e4, allow_nan=False)), max_size=60),
       st.integers(0, 20))
@example([("failed", 0.5), ("failed", 0.0)], 1)  # a job finished at 0.0 is older, not unfinished
def test_prune_keeps_every_active_job_and_the_newest_finished(records, keep):
    jobs = {}
    for i, (state, finished) in enumerate(records):
        job = _job(i, state, None if state in ("queued", "running") else finished)
        jobs[job.id] = job
    before = dict(jobs)
    removed = prune_finished(jobs, keep)

    active = {k for k, j in before.items() if j.state in ("queued", "running")}
    done = [j for j in before.values() if j.state not in ("queued", "running")]
    assert active <= set(jobs)  # no running or queued job is ever dropped
    kept_done = [j for j in jobs.values() if j.state not in ("queued", "running")]
    assert len(kept_done) == min(keep, len(done))
    assert set(removed) == set(before) - set(jobs) and not set(removed) & active
    if removed and kept_done:  # what was forgotten finished no later than anything kept
        assert max(before[k].finished for k in removed) <= min(j.finished for j in kept_done)


def test_a_long_session_remembers_running_jobs_and_the_newest_finished(tmp_path):
    """The manager's own bookkeeping (`_finish`, as each job's watcher calls it), over 250 jobs with 3 running
    throughout: the list never grows past keep_finished + the running ones, and the newest results stay readable."""
    events = []
    manager = TrainingManager(tmp_path, on_event=lambda kind, detail, **extra: events.append(extra["job"]))
    assert manager.keep_finished == KEEP_FINISHED == 100
    running = [_job(10_000 + i, "running", None) for i in range(3)]
    for job in running:
        manager.jobs[job.id] = job
    for i in range(250):
        job = _job(i, "running", None)
        manager.jobs[job.id] = job
        manager._pids[job.id] = 1000 + i
        manager._finish(job, "failed" if i % 7 == 0 else "cancelled", error="test")
        assert len(manager.jobs) <= KEEP_FINISHED + len(running) + 1
    assert len(events) == 250  # every job's end was still published
    assert len(manager.jobs) == KEEP_FINISHED + len(running)
    assert all(manager.get(job.id).state == "running" for job in running)
    assert [j.id for j in manager.recent() if j.state != "running"] == [f"j{i:04d}" for i in range(249, 149, -1)]
    assert manager.pid("j0000") is None and manager.pid("j0249") == 1249
    assert len(manager._pids) == KEEP_FINISHED
