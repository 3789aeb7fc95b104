"""The project's own MCAP recordings (app/recording/topics.py): the operator frames of a session, replayed.

Reads the `/operator/frame` channel (JSON messages: OperatorFrame + `recv_t`), as a stream, so a recording that
a crash cut short still replays up to its last complete message. Timestamps, in order of
preference: the sender's `t` when every message has one and it never goes backwards (the operator's own sample
clock, free of network jitter), else the server's `recv_t` (monotonic), else the MCAP log time. Messages are
checked one by one; an error names the message index and the field.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.records import Channel, Message

from app.core.errors import FormatError
from app.operator.angles import N_ANGLES
from app.recording.store import is_mcap, iter_records
from app.recording.topics import OPERATOR_FRAME
from app.sources.track import MotionTrack, nominal_rate


def read_mcap(path: str | Path) -> MotionTrack:
    """Read the operator frames of a recording; FormatError names the message and field at fault.

    Read as a stream, record by record, so a recording cut short by a crash (no summary, no footer, a
    half-written last record; see app/recording/recorder.py) replays up to its last complete message.
    """
    path = Path(path)
    sender_t: list[float | None] = []
    recv_t: list[float | None] = []
    log_t: list[float] = []
    angles: list[list[float]] = []
    channels: dict[int, Channel] = {}
    notes: list[str] = []

    def truncated(exc: Exception) -> None:
        notes.append(f"the file ends in a damaged or half-written record ({type(exc).__name__}; a crashed "
                     f"recording?): read the {len(angles)} operator frames before it")

    if not is_mcap(path):
        raise FormatError(f"{path}: not an MCAP file (no MCAP magic bytes)")
    k = 0
    for record in iter_records(path, truncated):
        if isinstance(record, Channel):
            channels[record.id] = record
            continue
        if not isinstance(record, Message):
            continue
        channel = channels.get(record.channel_id)
        if channel is None or channel.topic != OPERATOR_FRAME:
            continue
        where = f"{path}: {OPERATOR_FRAME} message {k}"
        k += 1
        if channel.message_encoding != "json":
            raise FormatError(f"{where}: encoding {channel.message_encoding!r}, expected 'json'")
        try:
            msg = json.loads(record.data)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise FormatError(f"{where}: not JSON ({exc})") from None
        if not isinstance(msg, dict):
            raise FormatError(f"{where}: a JSON {type(msg).__name__}, expected an object")
        a = msg.get("angles")
        if not (isinstance(a, list) and len(a) == N_ANGLES
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in a)):
            raise FormatError(f"{where}: field 'angles' must be {N_ANGLES} numbers, got {a!r:.80}")
        angles.append([float(v) for v in a])
        sender_t.append(_number(msg.get("t"), where, "t"))
        recv_t.append(_number(msg.get("recv_t"), where, "recv_t"))
        log_t.append(record.log_time / 1e9)
    if not angles:
        topics = sorted({c.topic for c in channels.values()})
        raise FormatError(f"{path}: no {OPERATOR_FRAME} messages (topics in the file: "
                          f"{', '.join(topics) or 'none'})" + (f"; {notes[0]}" if notes else ""))
    try:
        t, clock = _timestamps(sender_t, recv_t, log_t)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from None
    a = np.asarray(angles)
    if not np.all(np.isfinite(a)):
        k = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise FormatError(f"{path}: {OPERATOR_FRAME} message {k}: an angle is not finite")
    return MotionTrack(t, a, nominal_rate(t) or 60.0,
                       f"MCAP {path} ({len(t)} operator frames; times from {clock})", tuple(notes))


def _number(v: object, where: str, field: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FormatError(f"{where}: field {field!r} must be a number, got {v!r:.40}")
    return float(v)


def _monotonic(values: list[float | None]) -> bool:
    if any(v is None for v in values):
        return False
    arr = np.asarray(values, dtype=float)
    return bool(np.all(np.isfinite(arr)) and np.all(np.diff(arr) >= 0))


def _timestamps(sender_t: list[float | None], recv_t: list[float | None],
                log_t: list[float]) -> tuple[np.ndarray, str]:
    if _monotonic(sender_t):
        return np.asarray(sender_t, dtype=float), "the sender's t"
    if _monotonic(recv_t):
        return np.asarray(recv_t, dtype=float), "the server's recv_t"
    order = np.asarray(log_t)
    if np.all(np.diff(order) >= 0):
        return order, "the MCAP log times"
    raise FormatError("operator frames whose t, recv_t and log times all go backwards: cannot replay them")
