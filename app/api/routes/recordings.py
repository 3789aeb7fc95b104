"""Recordings: start and stop MCAP recordings of the session, list, download and delete them."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, Field, model_validator

from app.api.deps import ServiceDep, TokenDep
from app.api.errors import responses
from app.recording.export import ARCHIVE_FORMATS, ExportError
from app.recording.lerobot_export import export_archive as lerobot_archive
from app.recording.recorder import RecordingConflict, RecordingError
from app.recording.ros2bag_export import DEFAULT_TICKS, TICKS_RANGE
from app.recording.ros2bag_export import export_archive as ros2bag_archive
from app.recording.store import RecordingNotFound, RecordingStore
from app.recording.topics import RecordingKind
from app.teleop.recordings import RecordingManager
from app.teleop.service import TeleopService

router = APIRouter(prefix="/api/recordings", tags=["recordings"])


class StartRecording(BaseModel):
    name: str = Field(description="1-64 letters, digits, '_', '-', '.'; the file is <name>-<UTC timestamp>.mcap")
    kind: RecordingKind = "teleop"


#: The fields of an export request that belong to one format only.
_FORMAT_FIELDS = {"lerobot": ("fps", "task"), "ros2bag": ("ticks",)}


class ExportRecording(BaseModel):
    format: Literal["lerobot", "ros2bag"] = Field(
        "lerobot", description="lerobot: a LeRobot v3.0 dataset of one episode, resampled at `fps`; ros2bag: a "
                               "ROS 2 bag (MCAP storage, ROS 2 Jazzy's types) with every message at its recorded "
                               "time")
    fps: int = Field(30, ge=1, le=1000, description="lerobot: frames per second of the dataset")
    task: str | None = Field(None, max_length=500,
                             description="lerobot: the episode's task text (default: the kind's)")
    ticks: float = Field(DEFAULT_TICKS, ge=TICKS_RANGE[0], le=TICKS_RANGE[1],
                         description="ros2bag: a trajectory point's time_from_start, in command periods")
    archive: Literal["zip", "tar.gz"] = "zip"
    allow_partial: bool = Field(False, description="also export a recording cut short by a crash")

    @model_validator(mode="after")
    def _fields_of_its_format(self) -> ExportRecording:
        other = [f for fmt, fields in _FORMAT_FIELDS.items() if fmt != self.format for f in fields
                 if f in self.model_fields_set]
        if other:
            raise ValueError(f"{', '.join(other)}: not an option of the {self.format} export")
        return self


def _manager(service: TeleopService) -> RecordingManager:
    return service.recordings


def _store(service: TeleopService) -> RecordingStore:
    return service.recordings.store


@router.post("", status_code=status.HTTP_201_CREATED, dependencies=[TokenDep], responses=responses(400, 401, 409))
def start_recording(body: StartRecording, service: ServiceDep) -> dict:
    """Record every operator frame, raw and sent target, tool pose (in the targets), robot state (50 Hz) and
    event until stopped. A name already used is refused: recordings are never overwritten."""
    try:
        return _manager(service).start(body.name, body.kind).info()
    except RecordingConflict as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    except RecordingError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from exc


@router.post("/{rec_id}/stop", dependencies=[TokenDep], responses=responses(401, 404, 409))
def stop_recording(rec_id: str, service: ServiceDep) -> dict:
    """Stop a recording in progress and close its file."""
    manager = _manager(service)
    try:
        info = manager.stop(rec_id)
    except KeyError as exc:
        try:
            _store(service).path_of(rec_id)
        except RecordingNotFound:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from exc
        raise HTTPException(status.HTTP_409_CONFLICT, f"recording {rec_id!r} is not in progress") from exc
    return {**_store(service).summary(rec_id), **info}


@router.get("")
def list_recordings(service: ServiceDep) -> list[dict]:
    """Stored recordings, newest first; `recording` marks those in progress."""
    return recording_list(service)


def recording_list(service: TeleopService) -> list[dict]:
    """What `GET /api/recordings` answers (and `/ws/status` pushes)."""
    active = _manager(service).active
    out = []
    for summary in _store(service).list():
        rec = active.get(summary["id"])
        out.append({**summary, "recording": rec is not None, **({"dropped": rec.dropped} if rec else {})})
    return out


@router.get("/{rec_id}/info", responses=responses(404))
def recording_info(rec_id: str, service: ServiceDep) -> dict:
    """One recording's summary: name, kind, size, whether it is complete, messages per channel, duration."""
    try:
        return _store(service).summary(rec_id)
    except RecordingNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc


@router.get("/{rec_id}", responses={**responses(404), 200: {"content": {"application/octet-stream": {}},
                                                                 "description": "the MCAP file"}},
            response_class=FileResponse)
def download_recording(rec_id: str, service: ServiceDep) -> FileResponse:
    """The MCAP file (opens in Foxglove; `embody replay FILE` plays its operator frames)."""
    try:
        path = _store(service).path_of(rec_id)
    except RecordingNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)


@router.delete("/{rec_id}", dependencies=[TokenDep], responses=responses(401, 404, 409))
def delete_recording(rec_id: str, service: ServiceDep) -> dict:
    """Delete a stopped recording (409 while it is in progress)."""
    if rec_id in _manager(service).active:
        raise HTTPException(status.HTTP_409_CONFLICT, f"recording {rec_id!r} is in progress: stop it first")
    try:
        _store(service).delete(rec_id)
    except RecordingNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    return {"deleted": rec_id}


@router.post("/{rec_id}/export", dependencies=[TokenDep], responses={
    **responses(400, 401, 404, 409),
    200: {"content": {m: {} for m in ARCHIVE_FORMATS.values()},
          "description": "the dataset or the bag, as an archive holding its folder"}},
    response_class=Response)
def export_recording(rec_id: str, service: ServiceDep, body: ExportRecording | None = None
                     ) -> Response:
    """The recording as a LeRobot v3.0 dataset (one episode; the default) or, with `"format": "ros2bag"`, as a
    ROS 2 bag (a teleoperation, demonstration or calibration recording), answered as an archive holding the
    dataset's or the bag's folder, `<id>-lerobot/` or `<id>-ros2bag/`. A recording in progress, empty, cut short
    by a crash or of another robot is refused."""
    body = body or ExportRecording()
    try:
        path = _store(service).path_of(rec_id)
    except RecordingNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    if path.stem in _manager(service).active:
        raise HTTPException(status.HTTP_409_CONFLICT, f"recording {rec_id!r} is in progress: stop it first")
    try:
        if body.format == "ros2bag":
            data, filename = ros2bag_archive(path, f"{path.stem}-ros2bag", body.archive, ticks=body.ticks,
                                             robot=service.description.name, allow_partial=body.allow_partial)
        else:
            data, filename = lerobot_archive([path], f"{path.stem}-lerobot", body.archive, fps=body.fps,
                                             task=body.task, robot=service.description.name,
                                             allow_partial=body.allow_partial)
    except ExportError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from exc
    return Response(data, media_type=ARCHIVE_FORMATS[body.archive],
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})
