from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, UploadFile, status
from fastapi.responses import FileResponse

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses
from app.core.errors import BundleError
from app.teleop.models_store import DuplicateModelError, ModelNotFoundError
from app.teleop.service import TeleopService

router = APIRouter(prefix="/api/models", tags=["models"])


def _active_info(service) -> dict:
    if service.active is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no model is active")
    info = {"id": service.active.id, "file": service.active.path.name, "previous": service.previous_model_id}
    info["metrics"] = service.active.metadata.get("metrics")
    return info


@router.get("")
def list_models(service: ServiceDep) -> list[dict]:
    """Stored bundles for this robot, newest first; `active` marks the one driving the robot."""
    return model_list(service)


def model_list(service: TeleopService) -> list[dict]:
    """What `GET /api/models` answers (and `/ws/status` pushes)."""
    active = service.active.id if service.active else None
    return [{**m, "active": m["id"] == active} for m in service.models.list()]


@router.get("/active", responses=responses(404))
def active_model(service: ServiceDep) -> dict:
    """The bundle driving the robot now; 404 when none is active."""
    return _active_info(service)


@router.post("", status_code=status.HTTP_201_CREATED, dependencies=[TokenDep], responses=responses(400, 401, 409, 413))
async def upload_model(service: ServiceDep, request: Request, file: UploadFile) -> dict:
    """Upload a bundle (multipart field `file`). Validated in full before it is stored; the active model is
    untouched either way."""
    limit = service.settings.max_upload_bytes
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > limit + 65536:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"upload exceeds the limit of {limit} bytes")
    data = await file.read(limit + 1)
    if len(data) > limit:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"upload exceeds the limit of {limit} bytes")
    try:
        return service.models.add_upload(data)
    except DuplicateModelError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    except BundleError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, f"invalid bundle: {exc}") from exc


@router.post("/rollback", dependencies=[TokenDep], responses=responses(401, 404, 409, 503))
async def rollback(service: ServiceDep) -> dict:
    """Re-activate the model that was active before the last switch."""
    if not service.previous_model_id:
        raise HTTPException(status.HTTP_409_CONFLICT, "no previous model to roll back to")
    try:
        await service.activate(service.previous_model_id)
    except ModelNotFoundError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    return _active_info(service)


@router.post("/{model_id}/activate", dependencies=[TokenDep], responses=responses(400, 401, 404, 503))
async def activate(model_id: str, service: ServiceDep) -> dict:
    """Switch the active model atomically: frames are served by the old model until the new one is ready."""
    try:
        await service.activate(model_id)
    except ModelNotFoundError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    except BundleError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from exc
    return _active_info(service)


@router.get("/{model_id}", responses=responses(404))
def model_info(model_id: str, service: ServiceDep) -> dict:
    """One stored bundle's metadata: architecture, robot, datasets, training settings, metrics."""
    try:
        return service.models.summary(model_id)
    except ModelNotFoundError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc


@router.get("/{model_id}/download", responses=responses(404))
def download(model_id: str, service: ServiceDep) -> FileResponse:
    """The bundle's `.safetensors` file."""
    try:
        path = service.models.path_of(model_id)
    except ModelNotFoundError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    return FileResponse(path, media_type="application/octet-stream", filename=f"{model_id}.safetensors")
