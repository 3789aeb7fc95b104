from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses
from app.core.paths import is_stored_file

router = APIRouter(prefix="/api/training", tags=["training"])


class TrainingRequest(BaseModel):
    kind: Literal["mapper", "full"] = Field("mapper", description="mapper fine-tune, or VAE + mapper retrain")
    recordings: list[str] = Field(default_factory=list, description="recording ids whose pairs to add")
    include_base_pairs: bool = Field(True, description="train on the base operator pairs too")
    steps: int | None = Field(None, ge=1, le=200_000, description="optimiser steps (default: the fast schedule)")
    seed: int = 0
    base_model: str | None = Field(None, description="bundle to start from (default: the active one)")


def _recording_path(service, rec_id: str) -> str:
    directory = service.settings.recordings_dir
    path = directory / (rec_id if rec_id.endswith(".mcap") else f"{rec_id}.mcap")
    if not is_stored_file(path) or path.resolve().parent != directory.resolve():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no recording {rec_id!r} in {directory}")
    return str(path)


@router.post("", status_code=status.HTTP_202_ACCEPTED, dependencies=[TokenDep], responses=responses(401, 404, 409))
def start_training(request: TrainingRequest, service: ServiceDep) -> dict:
    """Start a retrain in a separate process. A finished job leaves a new bundle, not an active one."""
    base_id = request.base_model or (service.active.id if service.active else None)
    if base_id is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "no base model: activate one or name base_model")
    try:
        base_path = service.models.path_of(base_id)
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    spec = {"kind": request.kind, "base_bundle": str(base_path),
            "recordings": [_recording_path(service, r) for r in request.recordings],
            "include_base_pairs": request.include_base_pairs, "steps": request.steps, "seed": request.seed}
    job = service.training.start(spec)
    service.emit("training", f"job {job.id} started ({request.kind})", job=job.id, state=job.state)
    return job.public()


@router.get("")
def list_jobs(service: ServiceDep) -> list[dict]:
    return [job.public() for job in sorted(service.training.jobs.values(), key=lambda j: j.created, reverse=True)]


@router.get("/{job_id}", responses=responses(404))
def job_status(job_id: str, service: ServiceDep) -> dict:
    """State (queued, running, succeeded, failed, cancelled), progress 0..1, losses, the new bundle."""
    try:
        return service.training.get(job_id).public()
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from exc


@router.delete("/{job_id}", dependencies=[TokenDep], responses=responses(401, 404))
def cancel_job(job_id: str, service: ServiceDep) -> dict:
    try:
        return service.training.cancel(job_id).public()
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from exc
