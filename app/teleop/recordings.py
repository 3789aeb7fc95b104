"""The service's recordings: start and stop MCAP recordings of the running session (app.recording writes and
reads the files; this decides what goes into them).

A teleoperation recording takes every frame, target and event through the service's taps and samples the
measured state; a demonstration take's recording (`taps=False`) holds only what the take `add`s, plus the state.
"""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from app.recording import topics
from app.recording.foxglove import Box, FoxgloveScene
from app.recording.recorder import (
    Recorder,
    RecordingConflict,
    RecordingError,
    recording_id,
    safe_name,
    validate_name,
)
from app.recording.store import RecordingStore
from app.robots.description import RobotDescription
from app.robots.workcell import Scene
from app.teleop.models_store import ActiveModel
from app.teleop.taps import Taps

log = logging.getLogger("embody.recording")


class RecordingHost(Protocol):
    """What recordings read of the service (`TeleopService` is one)."""

    description: RobotDescription
    active: ActiveModel | None
    scene: Scene
    scene_targets: tuple[Box, ...]
    taps: Taps

    def measured_record(self) -> dict[str, Any] | None: ...  # the arm as last measured: t, q, dq, tool


class RecordingManager:
    """The recordings of one service: start, stop, the taps. The service builds its one (`service.recordings`)."""

    def __init__(self, service: RecordingHost, directory: Path) -> None:
        self.service = service
        self.directory = Path(directory)
        self.active: dict[str, Recorder] = {}
        self._lock = threading.Lock()

        self.store = RecordingStore(self.directory)

    def _state(self) -> dict[str, Any] | None:
        return self.service.measured_record()

    def start(self, name: str, kind: str = "teleop", *, taps: bool = True, robot_state: bool = True,
              extra_meta: dict[str, Any] | None = None) -> Recorder:
        """Start a recording `name` of `kind`. With `taps` it records every frame, target and event of the
        service (teleoperation); without, only what is `add`ed (demonstration pairs) plus the state."""
        validate_name(name)
        if kind not in topics.RECORDING_KINDS:
            raise RecordingError(f"recording kind {kind!r} is unknown; kinds: {', '.join(topics.RECORDING_KINDS)}")
        self.directory.mkdir(parents=True, exist_ok=True)
        with self._lock:
            taken = [r for r in self.store.ids() if r.rsplit("-", 1)[0] == name]
            taken += [r.id for r in self.active.values() if r.name == name]
            if taken:
                raise RecordingConflict(f"a recording named {name!r} exists ({taken[0]}): choose another name")
            rid = recording_id(name)
            path = self.directory / f"{rid}.mcap"
            active = self.service.active
            meta = {"robot": self.service.description.name, "model_id": active.id if active else None,
                    "started": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), **(extra_meta or {})}
            try:
                rec = Recorder(path, name=name, kind=kind, meta=meta,
                               state_fn=self._state if robot_state else None, foxglove=self._foxglove())
            except FileExistsError:
                raise RecordingConflict(f"{path.name} exists: recordings are never overwritten") from None
            self.active[rec.id] = rec
        if taps:
            self.service.taps.add(rec.tap)
        return rec

    def _foxglove(self) -> FoxgloveScene | None:
        """A scene builder for a new recording (its own kinematics: each recording's writer thread owns one)."""
        try:
            service = self.service
            return FoxgloveScene(service.description, service.scene_targets, lambda: service.scene)
        except Exception:  # noqa: BLE001 - without it the recording still holds everything but /tf and /scene
            log.exception("no Foxglove scene for the recording")
            return None

    def unused_name(self, base: str) -> str:
        """`base`, or `base-2`, `base-3`, ... : the first name no stored or running recording has."""
        taken = {r.rsplit("-", 1)[0] for r in self.store.ids()} | {r.name for r in self.active.values()}
        base = safe_name(base)[:58]
        if base not in taken:
            return base
        k = 2
        while f"{base}-{k}" in taken:
            k += 1
        return f"{base}-{k}"

    def stop(self, rec_id: str) -> dict[str, Any]:
        with self._lock:
            rec = self.active.pop(rec_id, None)
        if rec is None:
            raise KeyError(f"no recording {rec_id!r} in progress; in progress: {', '.join(self.active) or 'none'}")
        self.service.taps.remove(rec.tap)
        return rec.stop()

    def stop_all(self) -> None:
        for rec_id in list(self.active):
            try:
                self.stop(rec_id)
            except KeyError:
                pass
