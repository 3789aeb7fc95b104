"""MCAP recorders fed from the service's taps: the hot path enqueues, a writer thread writes (the service's
`app.teleop.recordings` decides when one starts and what it is fed).

`Recorder.tap(topic, msg)` is what the service calls for every frame, target and event: it stamps the wall clock
and puts the message on a bounded queue (never blocks; a full queue counts a drop instead of slowing the robot).
The writer thread serialises to JSON, writes one MCAP channel per topic (JSON encoding, JSON schema from
app.recording.schemas), samples `/robot/state` at 50 Hz, derives Foxglove's `/tf` and `/scene` (below), and closes the open chunk every `flush_s` seconds
(`Writer.flush()`): the file on disk then holds every message up to the last flush, so a SIGKILL of the server
loses at most `flush_s` (0.25 s) of data. Such a file lacks the MCAP summary and footer; app.recording.store reads
it with a streaming reader.

Foxglove's 3D panel (app.recording.foxglove): with each measured robot state (`/robot/state`; a recording without
a state sampler takes its `/robot/target` messages, `q_measured` when present), at most every `STATE_PERIOD_S`,
the writer adds a `/tf` of the arm's links and the operator's arm (from the newest `/operator/frame`); `/scene`
(the arm, the operator, the work table, the targets) is written at the start and every `SCENE_PERIOD_S`, so a
replay started anywhere shows it within a second.

A recording file is created exclusively (`open(..., "xb")`): an existing file is never overwritten.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from app.core.errors import EmbodyError
from app.operator.angles import ANGLE_NAMES
from app.recording import topics
from app.recording.foxglove import FoxgloveScene
from app.recording.schemas import schema_bytes

log = logging.getLogger("embody.recording")

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: Seconds between chunk flushes: what a crash can lose at most.
FLUSH_S = 0.25
#: /robot/state sample period (s).
STATE_PERIOD_S = 0.02
#: Seconds between two `/scene` messages.
SCENE_PERIOD_S = 1.0
#: Seconds between the writer's wakes: it drains what the taps enqueued since.
DRAIN_S = 0.01


class RecordingError(EmbodyError):
    """A recording request that cannot be honoured (bad name, name taken, unknown id)."""


class RecordingConflict(RecordingError):
    pass


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple | set):
        return list(o)
    return str(o)


def dumps(msg: Any) -> bytes:
    """One message as compact JSON (orjson, much cheaper than `json.dumps`, on the writer thread that shares the
    web process's interpreter; numpy arrays and scalars as lists and numbers; a non-finite float as null)."""
    return orjson.dumps(msg, default=_default, option=orjson.OPT_SERIALIZE_NUMPY)


def validate_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise RecordingError(f"recording name {name!r} is invalid: use 1-64 letters, digits, '_', '-' or '.', "
                             "starting with a letter or digit")
    return name


def safe_name(text: str) -> str:
    """`text` made into a valid recording name (invalid characters become '_', at most 64)."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", text).lstrip("_.-") or "recording"
    return name[:64]


def recording_id(name: str, when: datetime | None = None) -> str:
    """`<name>-<UTC timestamp>`: the file stem, unique per name and second."""
    when = when or datetime.now(UTC)
    return f"{name}-{when.strftime('%Y%m%dT%H%M%SZ')}"


@dataclass
class Recorder:
    """One recording being written. Create with `open`, feed with `tap`, finish with `stop`."""

    path: Path
    name: str
    kind: str
    meta: dict[str, Any]
    state_fn: Callable[[], dict[str, Any] | None] | None = None  # /robot/state sampler (None: not recorded)
    flush_s: float = FLUSH_S
    foxglove: FoxgloveScene | None = None  # /tf and /scene (None: not written)
    max_queue: int = 200_000
    id: str = ""
    started: float = field(default_factory=time.time)
    counts: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    stopped: float | None = None
    error: str | None = None

    def __post_init__(self) -> None:
        self.id = self.id or self.path.stem
        self._queue: queue.Queue[tuple[str, int, Any] | None] = queue.Queue(self.max_queue)
        self._fh = open(self.path, "xb")  # noqa: SIM115 - never overwrite; closed by stop()
        from mcap.writer import CompressionType, Writer

        # No compression: a chunk is written the moment it is flushed, and the recording stays readable by any
        # MCAP tool. 256 KiB chunks also bound what one chunk can hold between flushes.
        self._writer = Writer(self._fh, chunk_size=256 * 1024, compression=CompressionType.NONE)
        self._writer.start(profile="", library="embody")
        self._channels: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"recorder-{self.id}")
        self._stop = threading.Event()
        self._angles: list[float] | None = None  # the newest operator frame's, for /tf
        self._tf_ns = 0  # log time of the last /tf
        self._write(topics.META, time.time_ns(), {**self.meta, "name": self.name, "kind": self.kind,
                                                  "angle_names": list(ANGLE_NAMES)})
        self._write_scene()
        self._writer.flush()
        self._thread.start()

    # -- hot path ---------------------------------------------------------------------------------------------
    def tap(self, topic: str, msg: dict[str, Any]) -> None:
        """Called by the service for every message: enqueue, never block."""
        try:
            self._queue.put_nowait((topic, time.time_ns(), msg))
        except queue.Full:
            self.dropped += 1

    def add(self, topic: str, msg: dict[str, Any], log_ns: int | None = None) -> None:
        """Record a message that does not come from the service's taps (a kept demonstration take), with the
        log time it happened at (default: now). Waits for room in the queue rather than dropping it."""
        self._queue.put((topic, time.time_ns() if log_ns is None else int(log_ns), msg))

    # -- writer thread ----------------------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name, data = schema_bytes(topic)
            sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def _write(self, topic: str, log_ns: int, msg: Any) -> None:
        data = dumps(msg)
        seq = self.counts.get(topic, 0)
        self._writer.add_message(self._channel(topic), log_time=log_ns, publish_time=log_ns, data=data,
                                 sequence=seq)
        self.counts[topic] = seq + 1
        if self.foxglove is not None:
            self._derive(topic, log_ns, msg)

    def _derive(self, topic: str, log_ns: int, msg: Any) -> None:
        """Foxglove's `/tf` from a message just written (see the module docstring)."""
        if topic == topics.OPERATOR_FRAME:
            self._angles = msg.get("angles")
            return
        if topic != (topics.ROBOT_STATE if self.state_fn is not None else topics.ROBOT_TARGET):
            return
        if log_ns - self._tf_ns < STATE_PERIOD_S * 1e9 * 0.9:
            return
        self._tf_ns = log_ns
        q = msg.get("q_measured") or msg.get("q")
        try:
            tf = self.foxglove.transforms(log_ns, q, self._angles)
        except Exception as exc:  # noqa: BLE001 - a bad pose must not end the recording
            log.warning("recording %s: /tf not written: %s", self.id, exc)
            return
        self._write(topics.TF, log_ns, tf)

    def _write_scene(self) -> None:
        if self.foxglove is not None:
            now = time.time_ns()
            self._write(topics.SCENE, now, self.foxglove.scene(now))

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        next_state = time.monotonic()
        next_scene = next_state + SCENE_PERIOD_S
        try:
            ending = False
            while not ending:
                # Wake on a clock, never on a message: a tap only enqueues, so the writer's work neither follows
                # each frame into the web process's interpreter nor wakes this thread 400 times a second.
                now = time.monotonic()
                wake = min(now + DRAIN_S, next_flush, next_state if self.state_fn else next_flush)
                if wake > now:
                    time.sleep(wake - now)
                while True:
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        break
                    if item is None:
                        ending = True
                        break
                    topic, log_ns, msg = item
                    try:
                        self._write(topic, log_ns, msg)
                    except (TypeError, ValueError) as exc:  # one bad message must not end the recording
                        log.warning("recording %s: %s message not written: %s", self.id, topic, exc)
                now = time.monotonic()
                if self.state_fn is not None and now >= next_state:
                    next_state = now + STATE_PERIOD_S
                    try:
                        state = self.state_fn()
                        if state is not None:  # (none before the arm's first measurement)
                            self._write(topics.ROBOT_STATE, time.time_ns(), state)
                    except Exception as exc:  # noqa: BLE001 - a failing sampler must not end the recording
                        log.warning("recording %s: robot state not sampled: %s", self.id, exc)
                if self.foxglove is not None and now >= next_scene:
                    next_scene = now + SCENE_PERIOD_S
                    self._write_scene()
                if now >= next_flush:
                    self._writer.flush()
                    next_flush = now + self.flush_s
        except Exception as exc:  # noqa: BLE001 - disk full, closed file: keep the service alive, say so
            self.error = f"{type(exc).__name__}: {exc}"
            log.exception("recording %s failed", self.id)

    def stop(self) -> dict[str, Any]:
        """Drain the queue, write the summary and footer, fsync and close. Idempotent."""
        if self.stopped is None:
            self._queue.put(None)  # blocks only if full: the writer is draining it
            self._thread.join(timeout=30)
            try:
                self._writer.finish()
                self._fh.flush()
                os.fsync(self._fh.fileno())
            except Exception as exc:  # noqa: BLE001
                self.error = self.error or f"{type(exc).__name__}: {exc}"
            finally:
                self._fh.close()
            self.stopped = time.time()
        return self.info()

    @property
    def recording(self) -> bool:
        return self.stopped is None

    def info(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "kind": self.kind, "file": self.path.name,
                "recording": self.recording, "started": self.started, "stopped": self.stopped,
                "duration_s": round((self.stopped or time.time()) - self.started, 3),
                "messages": dict(self.counts), "dropped": self.dropped, "error": self.error}
