"""Training jobs in a separate process, so a retrain never stalls the control loop.

Each job is a `multiprocessing` spawn child running `app.learning.jobs.run_training_job` at a lower CPU
priority with one torch thread; progress comes back over a queue. A finished job leaves a new bundle in
`models/` (not an active one); a cancelled or killed job leaves nothing (the job writes atomically) and is
marked `cancelled` or `failed`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from app.learning.jobs import TrainingKind, TrainingSpec, run_training_job
from app.teleop.cpu_pin import move_to

JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]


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


def _child(spec: TrainingSpec, queue: Any, cancel: Any, cpus: set[int] | None = None) -> None:  # spawned

    move_to(cpus)  # off the pinned service's CPU (`--cpu`), if it has one
    try:
        os.nice(10)
    except OSError:
        pass
    try:
        import torch

        torch.set_num_threads(1)

        path = run_training_job(spec, report=queue.put, should_stop=cancel.is_set)
        queue.put({"result": str(path)})
    except BaseException as exc:  # report everything; the parent marks the job
        queue.put({"error": f"{type(exc).__name__}: {exc}", "cancelled": cancel.is_set()})


class TrainingManager:
    def __init__(self, out_dir: Path, on_event: Any = None) -> None:
        self.out_dir = Path(out_dir)
        self.jobs: dict[str, TrainingJob] = {}
        self._procs: dict[str, tuple[Any, Any, Any]] = {}
        self._ctx = mp.get_context("spawn")
        self._on_event = on_event  # callable(kind, detail, **extra), thread-safe
        self._lock = threading.Lock()
        self.cpus: set[int] | None = None  # where training processes run (set when the service is pinned: --cpu)

    def start(self, spec: TrainingSpec | dict[str, Any]) -> TrainingJob:
        """Start `spec` (a `TrainingSpec`, or its fields) with this manager's folder as `out_dir`."""
        job_id = uuid.uuid4().hex[:10]
        spec = TrainingSpec.model_validate(spec).model_copy(update={"out_dir": self.out_dir})
        job = TrainingJob(id=job_id, kind=spec.kind, spec=spec)
        queue, cancel = self._ctx.Queue(), self._ctx.Event()
        proc = self._ctx.Process(target=_child, args=(spec, queue, cancel, self.cpus), name=f"embody-train-{job_id}",
                                 daemon=True)
        with self._lock:
            self.jobs[job_id] = job
            self._procs[job_id] = (proc, queue, cancel)
        proc.start()
        job.state = "running"
        threading.Thread(target=self._watch, args=(job_id,), daemon=True, name=f"train-watch-{job_id}").start()
        return job

    def _watch(self, job_id: str) -> None:
        job = self.jobs[job_id]
        proc, queue, cancel = self._procs[job_id]
        while True:
            try:
                msg = queue.get(timeout=0.2)
            except Exception:
                if not proc.is_alive():
                    # drain what is left, then decide
                    try:
                        msg = queue.get(timeout=0.2)
                    except Exception:
                        break
                else:
                    continue
            if "result" in msg:
                self._finish(job, "succeeded", bundle_path=msg["result"])
                break
            if "error" in msg:
                self._finish(job, "cancelled" if msg.get("cancelled") else "failed", error=msg["error"])
                break
            job.progress = float(msg.get("progress", job.progress))
            job.step = int(msg.get("step", job.step))
            if isinstance(msg.get("loss"), (int, float)):
                job.losses.append({k: float(v) for k, v in msg.items()
                                   if k in ("step", "loss", "val_loss") and v is not None})
        proc.join(timeout=5)
        if job.state == "running":
            state = "cancelled" if cancel.is_set() else "failed"
            self._finish(job, state, error=f"training process ended with exit code {proc.exitcode}")

    def _finish(self, job: TrainingJob, state: JobState, *, bundle_path: str | None = None,
                error: str | None = None) -> None:
        job.state, job.error, job.finished = state, error, time.time()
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
                job.state, job.error = "failed", f"new bundle unreadable: {exc}"
        if self._on_event:
            self._on_event("training", f"job {job.id} {job.state}", job=job.id, state=job.state,
                           bundle=job.bundle_id)

    def get(self, job_id: str) -> TrainingJob:
        try:
            return self.jobs[job_id]
        except KeyError:
            raise KeyError(f"no training job {job_id!r}") from None

    def cancel(self, job_id: str) -> TrainingJob:
        job = self.get(job_id)
        proc, _, cancel = self._procs[job_id]
        if job.state == "running":
            cancel.set()
            proc.join(timeout=3)
            if proc.is_alive():
                proc.terminate()
        return job

    def pid(self, job_id: str) -> int | None:
        return self._procs[job_id][0].pid

    def shutdown(self) -> None:
        for job_id, (proc, _, cancel) in list(self._procs.items()):
            if proc.is_alive():
                cancel.set()
                proc.terminate()
                proc.join(timeout=2)
            self.jobs[job_id].state = self.jobs[job_id].state if self.jobs[job_id].finished else "cancelled"
