"""Starting a retrain: the one place a `TrainingSpec` is built from what a person chose (recordings by id, the
kind, the steps, the bundle to start from), for the REST route, the console's panel and calibration alike. The
service builds its one (`service.retraining`)."""

from __future__ import annotations

from typing import Any, Protocol

from app.core.errors import EmbodyError
from app.learning.jobs import TrainingKind, TrainingSpec
from app.teleop.models_store import ActiveModel, ModelStore
from app.teleop.recordings import RecordingManager
from app.teleop.training import TrainingJob, TrainingManager


class NoBaseModel(EmbodyError):
    """A retrain asked for with no model to start from."""


class RetrainHost(Protocol):
    """What a retrain uses of the service (`TeleopService` is one)."""

    models: ModelStore
    active: ActiveModel | None
    training: TrainingManager
    recordings: RecordingManager

    def emit(self, kind: str, detail: str | None = None, **extra: Any) -> None: ...


class Retraining:
    def __init__(self, service: RetrainHost) -> None:
        self.service = service

    def start(self, recordings: list[str], *, kind: TrainingKind = "mapper", steps: int | None = None,
              include_base_pairs: bool = True, seed: int = 0, base_model: str | None = None,
              recording_fraction: float | None = None, lr: float | None = None) -> TrainingJob:
        """Start a retrain from `base_model` (default: the active bundle) on `recordings` (ids or file names of
        the service's stored recordings); `recording_fraction` and `lr` as in `TrainingSpec`. `NoBaseModel` when there is
        none; `KeyError` for an unknown model, `RecordingNotFound` (a KeyError) for an unknown recording, both
        naming the stored ones. The job validates on held-out pairs and leaves a new bundle, not an active one."""
        service = self.service
        if base_model:
            base = service.models.path_of(base_model)
        elif service.active is not None:
            base = service.active.path
        else:
            raise NoBaseModel("no base model: activate one or name base_model")
        store = service.recordings.store
        spec = TrainingSpec(kind=kind, base_bundle=base, recordings=[store.path_of(r) for r in recordings],
                            include_base_pairs=include_base_pairs, steps=steps, seed=seed,
                            recording_fraction=recording_fraction, lr=lr)
        job = service.training.start(spec)
        service.emit("training", f"job {job.id} started ({kind})", job=job.id, state=job.state)
        return job
