from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses
from app.learning.jobs import TrainingKind
from app.teleop.retrain import NoBaseModel
from app.teleop.service import TeleopService

router = APIRouter(prefix="/api/training", tags=["training"])


class TrainingRequest(BaseModel):
    kind: TrainingKind = Field("mapper", description="mapper fine-tune, or VAE + mapper retrain")
    recordings: list[str] = Field(default_factory=list, description="recording ids whose pairs to add")
    include_base_pairs: bool = Field(True, description="train on the base operator pairs too")
    steps: int | None = Field(None, ge=1, le=200_000, description="optimiser steps (default: the fast schedule)")
    seed: int = 0
    base_model: str | None = Field(None, description="bundle to start from (default: the active one)")


@router.post("", status_code=status.HTTP_202_ACCEPTED, dependencies=[TokenDep], responses=responses(401, 404, 409))
def start_training(request: TrainingRequest, service: ServiceDep) -> dict:
    """Start a retrain in a separate process. A finished job leaves a new bundle, not an active one."""
    try:
        job = service.retraining.start(request.recordings, kind=request.kind, steps=request.steps,
                                       include_base_pairs=request.include_base_pairs, seed=request.seed,
                                       base_model=request.base_model)
    except NoBaseModel as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    except KeyError as exc:  # an unknown model or recording
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    return job.public()


@router.get("")
def list_jobs(service: ServiceDep) -> list[dict]:
    """Recent training jobs, with their state and progress."""
    return job_list(service)


def job_list(service: TeleopService) -> list[dict]:
    """What `GET /api/training` answers (and `/ws/status` pushes)."""
    return [job.public() for job in service.training.recent()]


@router.get("/{job_id}", responses=responses(404))
def job_status(job_id: str, service: ServiceDep) -> dict:
    """State (queued, running, succeeded, failed, cancelled), progress 0..1, losses, the new bundle."""
    try:
        return service.training.get(job_id).public()
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from exc


@router.delete("/{job_id}", dependencies=[TokenDep], responses=responses(401, 404))
def cancel_job(job_id: str, service: ServiceDep) -> dict:
    """Ask a running job to stop (its process is ended if it has not within a few seconds)."""
    try:
        return service.training.cancel(job_id).public()
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from exc
