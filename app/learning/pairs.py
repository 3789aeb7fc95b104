"""Demonstration pairs from MCAP recordings: the data a mapper fine-tune learns from.

A demonstration recording carries, on topic app.recording.topics.DEMO_PAIR, JSON messages
`{"t": s, "angles": [12 deg], "window": [[14], [14]], "latent": [10]}`: the operator's angles and the robot
window they were mimicking. The stored latent belongs to whichever VAE was active when recording, so trainers
recompute latents with their own encoder; only angles and windows are returned here.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from mcap.records import Channel, Message

from app.core.errors import FormatError
from app.operator.angles import N_ANGLES
from app.recording.store import is_mcap, iter_records
from app.recording.topics import DEMO_PAIR


def _numbers(value: object, n: int, what: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, list) else type(value).__name__
        raise ValueError(f"{what} must be a list of {n} numbers, got {got}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{what}[{i}] is {v!r}, not a finite number")
        out.append(float(v))
    return out


def _read_file(path: Path) -> tuple[list[list[float]], list[list[list[float]]]]:
    if not path.is_file():
        raise FormatError(f"{path}: no such recording")
    if not is_mcap(path):
        raise FormatError(f"{path}: not a readable MCAP recording (no MCAP magic bytes)")
    angles, windows = [], []
    channels: dict[int, str] = {}
    k = 0
    for record in iter_records(path):  # a crash-truncated recording: its pairs up to the last complete record
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        if not isinstance(record, Message) or channels.get(record.channel_id) != DEMO_PAIR:
            continue
        where = f"{path}: {DEMO_PAIR} message {k} (log time {record.log_time} ns)"
        k += 1
        try:
            obj = json.loads(record.data)
            if not isinstance(obj, dict):
                raise ValueError("not a JSON object")
            a = _numbers(obj.get("angles"), N_ANGLES, "angles")
            w = obj.get("window")
            if not isinstance(w, list) or len(w) != 2:
                raise ValueError("window must be 2 rows of 14 numbers")
            rows = [_numbers(row, 14, f"window[{i}]") for i, row in enumerate(w)]
        except (ValueError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FormatError(f"{where}: {exc}") from None
        angles.append(a)
        windows.append(rows)
    if not angles:
        raise FormatError(f"{path}: no {DEMO_PAIR} messages (record a demonstration to get training pairs)")
    return angles, windows


def load_pairs_from_recordings(paths: Iterable[str | Path]) -> tuple[np.ndarray, np.ndarray]:
    """(angles (N, 12) deg float32, windows (N, 2, 14) float32) from every DEMO_PAIR message of `paths`."""
    angles: list[list[float]] = []
    windows: list[list[list[float]]] = []
    paths = [Path(p) for p in paths]
    if not paths:
        raise FormatError("no recordings given")
    for path in paths:
        a, w = _read_file(path)
        angles += a
        windows += w
    return np.asarray(angles, dtype=np.float32), np.asarray(windows, dtype=np.float32)


def write_demo_pairs(path: str | Path, angles: np.ndarray, windows: np.ndarray,
                     latent: np.ndarray | None = None, rate_hz: float = 40.0) -> Path:
    """Write a minimal demonstration MCAP with DEMO_PAIR messages (tests and the data-import tools)."""
    from mcap.writer import Writer

    path = Path(path)
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        schema = w.register_schema(name="DemoPair", encoding="jsonschema", data=json.dumps(
            {"type": "object", "properties": {"t": {"type": "number"}, "angles": {"type": "array"},
                                              "window": {"type": "array"}, "latent": {"type": "array"}}}).encode())
        channel = w.register_channel(topic=DEMO_PAIR, message_encoding="json", schema_id=schema)
        for i in range(len(angles)):
            t = i / rate_hz
            msg = {"t": t, "angles": np.asarray(angles[i], float).tolist(),
                   "window": np.asarray(windows[i], float).tolist(),
                   "latent": [] if latent is None else np.asarray(latent[i], float).tolist()}
            ns = int(t * 1e9)
            w.add_message(channel, log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
        w.finish()
    return path
