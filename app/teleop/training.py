"""Training jobs in a separate process, so a retrain never stalls the control loop.

Each job is a `multiprocessing` spawn child running `app.learning.jobs.run_training_job` at a lower CPU
priority with one torch thread; progress comes back over a one-way pipe. A finished job leaves a new bundle in
`models/` (not an active one); a cancelled or killed job leaves nothing (the job writes atomically) and is
marked `cancelled` or `failed`. The manager remembers every running job and the newest `keep_finished`
finished ones (`KEEP_FINISHED`); older finished records are forgotten as new ones finish, so a long session's
job list stays bounded (their bundles stay in `models/`).

What this process holds of a job's child (the pipe's read end, the process's sentinel and its launch pipe) is
closed when the child has ended and before the job's final state is published, so a job that reads as finished
holds no file descriptor, however many jobs ran or overlapped. The pipe's write end belongs to the child alone:
the parent closes its copy as soon as the child is started.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any, Literal

from app.learning.jobs import Report, TrainingKind, TrainingSpec, run_training_job

JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]

#: How long a child may take to exit after its last message before it is terminated.
EXIT_GRACE_S = 10.0
#: Finished job records a manager keeps (the newest); queued and running ones are always kept.
KEEP_FINISHED = 100
ACTIVE_STATES: frozenset[str] = frozenset({"queued", "running"})


@dataclass
class TrainingJob:
    id: str
    kind: TrainingKind
    spec: TrainingSpec
    state: JobState = "queued"
    progress: float = 0.0
    step: int = 0
    losses: list[dict[str, float]] = field(default_factory=list)
    created: float = field(default_factory=time.time)
    finished: float | None = None
    bundle_id: str | None = None
    bundle_path: str | None = None
    error: str | None = None
    metrics: dict[str, Any] | None = None

    def public(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("spec")
        d["recordings"] = [str(p) for p in self.spec.recordings]
        d["losses"] = self.losses[-200:]
        return d


def prune_finished(jobs: dict[str, TrainingJob], keep: int) -> list[str]:
    """Remove from `jobs` all but the `keep` newest finished jobs (by `finished`, then `created`); queued and
    running jobs stay. Returns the removed ids, oldest first."""
    done = [job for job in jobs.values() if job.state not in ACTIVE_STATES]
    if len(done) <= keep:
        return []
    done.sort(key=lambda job: (job.created if job.finished is None else job.finished, job.created))
    removed = [job.id for job in done[:len(done) - keep]]
    for job_id in removed:
        del jobs[job_id]
    return removed


def _reporter(conn: Connection) -> Report:
    """`report` for the child: one message at a time down the pipe, from whichever thread reports."""
    lock = threading.Lock()

    def report(msg: dict[str, Any]) -> None:
        with lock:
            conn.send(msg)

    return report


def lower_priority() -> str:
    """Let the calling process (a training job) run only on CPU time that nothing else wants: `SCHED_IDLE` where
    the OS has it (Linux; any process may lower its own policy), else nice +10. The servo loop, the web
    process, the scene and a browser on the same CPUs then preempt it at once instead of sharing their CPU with
    it. Returns which."""
    idle = getattr(os, "SCHED_IDLE", None)
    if idle is not None:
        try:
            os.sched_setscheduler(0, idle, os.sched_param(0))
            return "idle"
        except OSError:
            pass
    try:
        os.nice(10)
        return "nice"
    except OSError:
        return "normal"


def _child(spec: TrainingSpec, conn: Connection, cancel: Any) -> None:  # spawned
    lower_priority()
    report = _reporter(conn)
    try:
        import torch

        torch.set_num_threads(1)

        path = run_training_job(spec, report=report, should_stop=cancel.is_set)
        report({"result": str(path)})
    except BaseException as exc:  # report everything; the parent marks the job
        try:
            report({"error": f"{type(exc).__name__}: {exc}", "cancelled": cancel.is_set()})
        except OSError:  # the parent is gone: nobody to tell
            pass
    finally:
        conn.close()


@dataclass
class _Run:
    """A job's child process and this process's handles on it (the pipe's read end, the cancel flag). Only the
    job's watcher thread releases them; `done` is set once they are closed and the job's final state is set."""

    proc: BaseProcess
    reader: Connection
    cancel: Any  # the spawn context's Event, polled by the child
    exitcode: int | None = None
    done: threading.Event = field(default_factory=threading.Event)
    _closed: bool = False
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def signal(self, kill: bool = False) -> None:
        """SIGTERM (or SIGKILL) the child if it still runs; a no-op once released."""
        with self._lock:
            if not self._closed and self.proc.is_alive():
                (self.proc.kill if kill else self.proc.terminate)()

    def release(self) -> None:
        """Reap the child (terminating, then killing, one that does not exit after its last message) and close
        every descriptor this process holds for it."""
        self.proc.join(EXIT_GRACE_S)
        if self.proc.is_alive():
            self.signal()
            self.proc.join(2.0)
        if self.proc.is_alive():
            self.signal(kill=True)
            self.proc.join()
        with self._lock:
            self.exitcode = self.proc.exitcode
            self.reader.close()
            self.proc.close()  # the sentinel and the launch pipe
            self._closed = True


class TrainingManager:
    def __init__(self, out_dir: Path, on_event: Any = None, keep_finished: int = KEEP_FINISHED) -> None:
        self.out_dir = Path(out_dir)
        self.keep_finished = keep_finished
        self.jobs: dict[str, TrainingJob] = {}  # running ones and the newest `keep_finished` finished ones
        self._runs: dict[str, _Run] = {}  # jobs whose child has not been released yet
        self._pids: dict[str, int | None] = {}
        self._ctx = mp.get_context("spawn")
        self._on_event = on_event  # callable(kind, detail, **extra), thread-safe
        self._lock = threading.Lock()

    def start(self, spec: TrainingSpec | dict[str, Any]) -> TrainingJob:
        """Start `spec` (a `TrainingSpec`, or its fields) with this manager's folder as `out_dir`."""
        job_id = uuid.uuid4().hex[:10]
        spec = TrainingSpec.model_validate(spec).model_copy(update={"out_dir": self.out_dir})
        job = TrainingJob(id=job_id, kind=spec.kind, spec=spec)
        reader, writer = self._ctx.Pipe(duplex=False)
        cancel = self._ctx.Event()
        proc = self._ctx.Process(target=_child, args=(spec, writer, cancel), name=f"embody-train-{job_id}",
                                 daemon=True)
        try:
            proc.start()
        except BaseException:
            reader.close()
            raise
        finally:
            writer.close()  # the child has its own copy; ours would keep the pipe from ever reaching EOF
        run = _Run(proc, reader, cancel)
        with self._lock:
            self.jobs[job_id] = job
            self._runs[job_id] = run
            self._pids[job_id] = proc.pid
        job.state = "running"
        threading.Thread(target=self._watch, args=(job_id, run), daemon=True, name=f"train-watch-{job_id}").start()
        return job

    def _follow(self, job: TrainingJob, run: _Run) -> dict[str, Any]:
        """Progress messages into `job` until the child's last word (a result or an error), or `{}` when it ended
        without one (killed, crashed)."""
        while True:
            ready = wait([run.reader, run.proc.sentinel])
            if run.reader not in ready and not run.reader.poll():
                return {}  # the child ended; a process it left behind may still hold the pipe
            try:
                msg = run.reader.recv()
            except EOFError:
                return {}
            if "result" in msg or "error" in msg:
                return msg
            job.progress = float(msg.get("progress", job.progress))
            job.step = int(msg.get("step", job.step))
            if isinstance(msg.get("loss"), (int, float)):
                job.losses.append({k: float(v) for k, v in msg.items()
                                   if k in ("step", "loss", "val_loss") and v is not None})

    def _watch(self, job_id: str, run: _Run) -> None:
        job = self.jobs[job_id]
        try:
            last = self._follow(job, run)
        except Exception as exc:  # a message that does not unpickle: the job cannot be followed
            last = {"error": f"training job unreadable: {type(exc).__name__}: {exc}"}
        run.release()
        with self._lock:
            self._runs.pop(job_id, None)
        try:
            if "result" in last:
                self._finish(job, "succeeded", bundle_path=last["result"])
            elif "error" in last:
                self._finish(job, "cancelled" if last.get("cancelled") or run.cancel.is_set() else "failed",
                             error=last["error"])
            else:
                self._finish(job, "cancelled" if run.cancel.is_set() else "failed",
                             error=f"training process ended with exit code {run.exitcode}")
        finally:
            run.done.set()

    def _finish(self, job: TrainingJob, state: JobState, *, bundle_path: str | None = None,
                error: str | None = None) -> None:
        if bundle_path:
            job.bundle_path = bundle_path
            job.progress = 1.0
            try:
                import json

                from safetensors import safe_open

                with safe_open(bundle_path, framework="numpy") as fh:
                    meta = fh.metadata() or {}
                job.bundle_id = meta.get("id")
                job.metrics = json.loads(meta.get("metrics", "null"))
            except Exception as exc:  # the bundle is there but unreadable: say so
                state, error = "failed", f"new bundle unreadable: {exc}"
        job.state, job.error, job.finished = state, error, time.time()
        with self._lock:
            for job_id in prune_finished(self.jobs, self.keep_finished):
                self._pids.pop(job_id, None)
        if self._on_event:
            self._on_event("training", f"job {job.id} {job.state}", job=job.id, state=job.state,
                           bundle=job.bundle_id)

    def recent(self) -> list[TrainingJob]:
        """The jobs it remembers, newest first (a copy: safe beside jobs starting and finishing)."""
        with self._lock:
            jobs = list(self.jobs.values())
        return sorted(jobs, key=lambda job: job.created, reverse=True)

    def get(self, job_id: str) -> TrainingJob:
        try:
            return self.jobs[job_id]
        except KeyError:
            raise KeyError(f"no training job {job_id!r}") from None

    def cancel(self, job_id: str) -> TrainingJob:
        """Ask a running job to stop; terminate its process if it has not ended within 3 s."""
        job = self.get(job_id)
        run = self._runs.get(job_id)
        if run is not None:
            run.cancel.set()
            if not run.done.wait(3.0):
                run.signal()
        return job

    def running(self) -> int:
        """How many jobs' processes are running now (started, not yet ended and released)."""
        return len(self._runs)

    def pid(self, job_id: str) -> int | None:
        return self._pids.get(job_id)

    def shutdown(self) -> None:
        """Stop every running job; each one's watcher reaps its process and closes its descriptors."""
        with self._lock:
            runs = list(self._runs.values())
        for run in runs:
            run.cancel.set()
            run.signal()
        for run in runs:
            if not run.done.wait(5.0):
                run.signal(kill=True)
                run.done.wait(5.0)
