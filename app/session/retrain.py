"""Starting a retrain: the one place a `TrainingSpec` is built from what a person chose (recordings by id, the
kind, the steps, the bundle to start from), for the REST route, the console's panel and calibration alike."""

from __future__ import annotations

from app.core.errors import EmbodyError
from app.learning.jobs import TrainingKind, TrainingSpec
from app.recording.store import RecordingStore
from app.teleop.service import TeleopService
from app.teleop.training import TrainingJob


class NoBaseModel(EmbodyError):
    """A retrain asked for with no model to start from."""


def start_retrain(service: TeleopService, store: RecordingStore, recordings: list[str], *,
                  kind: TrainingKind = "mapper", steps: int | None = None, include_base_pairs: bool = True,
                  seed: int = 0, base_model: str | None = None) -> TrainingJob:
    """Start a retrain from `base_model` (default: the active bundle) on `recordings` (ids or file names in the
    store). `NoBaseModel` when there is none; `KeyError` for an unknown model, `RecordingNotFound` (a KeyError)
    for an unknown recording, both naming the stored ones. The job validates on held-out pairs and leaves a new
    bundle, not an active one."""
    if base_model:
        base = service.models.path_of(base_model)
    elif service.active is not None:
        base = service.active.path
    else:
        raise NoBaseModel("no base model: activate one or name base_model")
    spec = TrainingSpec(kind=kind, base_bundle=base,
                        recordings=[store.path_of(r) for r in recordings],
                        include_base_pairs=include_base_pairs, steps=steps, seed=seed)
    job = service.training.start(spec)
    service.emit("training", f"job {job.id} started ({kind})", job=job.id, state=job.state)
    return job
