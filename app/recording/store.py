"""The recordings folder: list, read, download, delete, and the repair of a recording cut short by a crash.

A recording whose server was killed ends after its last flushed chunk, without the MCAP summary and footer
(and perhaps with a half-written record). `iter_records` (the one MCAP reader: `read_messages`, replay and the
training pairs read through it) reads such a file with a streaming reader up to the last complete record; `repair` truncates the half record and appends an empty summary (DataEnd + Footer +
magic), which makes the file a valid MCAP that every tool, `embody replay` included, opens. Repair only ever cuts
a partial record at the tail: no complete message is touched, and files in progress are never repaired.
"""

from __future__ import annotations

import json
import struct
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from app.core.paths import is_stored_file
from app.recording import topics

MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_OP_DATA_END = 0x0F


class RecordingNotFound(KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def _scan(data: bytes) -> tuple[int, bool]:
    """(offset after the last complete record, whether a footer was found)."""
    pos = len(MAGIC)
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            break
        if op == _OP_FOOTER:
            return end, True
        pos = end
    return pos, False


def is_complete(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
        fh.seek(max(0, path.stat().st_size - 8 - 29))
        tail = fh.read()
    return head == MAGIC and tail.endswith(MAGIC) and len(tail) >= 8 + 29 and tail[0] == _OP_FOOTER


def repair(path: Path) -> bool:
    """Close a recording cut short by a crash (see the module docstring). True when the file was changed."""
    path = Path(path)
    if is_complete(path):
        return False
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError(f"{path.name}: not an MCAP file (no MCAP magic bytes)")
    end, footer = _scan(data)
    if footer:
        return False
    data_end = bytes([_OP_DATA_END]) + struct.pack("<QI", 4, 0)
    footer_rec = bytes([_OP_FOOTER]) + struct.pack("<QQQI", 20, 0, 0, 0)
    with open(path, "r+b") as fh:
        fh.truncate(end)
        fh.seek(end)
        fh.write(data_end + footer_rec + MAGIC)
    return True


def is_mcap(path: str | Path) -> bool:
    """Whether the file starts with the MCAP magic bytes."""
    with open(path, "rb") as fh:
        return fh.read(len(MAGIC)) == MAGIC


def iter_records(path: str | Path, on_truncated: Callable[[Exception], None] | None = None) -> Iterator[Any]:
    """Every record of an MCAP file in file order (`mcap.records.Channel`, `Message`, ...), complete and
    crash-truncated files alike: the project's one MCAP reader. A damaged or half-written record (the end of a
    crashed recording) ends the iteration; `on_truncated` is told why."""
    with open(path, "rb") as fh:
        records = StreamReader(fh, skip_magic=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except (McapError, struct.error, EOFError, ValueError) as exc:
                if on_truncated is not None:
                    on_truncated(exc)
                return
            yield record


def read_messages(path: str | Path, topic_filter: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log time ns, decoded JSON message) in file order; reads complete and crash-truncated files alike
    (`iter_records`)."""
    wanted = set(topic_filter) if topic_filter is not None else None
    channels: dict[int, str] = {}
    for record in iter_records(path):
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Message):
            topic = channels.get(record.channel_id, "?")
            if wanted is None or topic in wanted:
                yield topic, record.log_time, json.loads(record.data)


class RecordingStore:
    """The MCAP files of one folder. Ids are file stems (`<name>-<UTC timestamp>`)."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self._cache: dict[Path, tuple[tuple[float, int], dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def ids(self) -> list[str]:
        if not self.directory.is_dir():
            return []
        return sorted(p.stem for p in self.directory.glob("*.mcap") if not p.name.startswith("."))

    def path_of(self, rec_id: str) -> Path:
        stem = rec_id[:-5] if rec_id.endswith(".mcap") else rec_id
        path = self.directory / f"{stem}.mcap"
        if "/" in stem or "\\" in stem or stem.startswith(".") or not is_stored_file(path):
            raise RecordingNotFound(f"no recording {rec_id!r}; stored: {', '.join(self.ids()) or 'none'}")
        return path

    def summary(self, rec_id: str) -> dict[str, Any]:
        """id, name, kind, file, bytes, complete, messages per topic, duration and the /meta record."""
        path = self.path_of(rec_id)
        st = path.stat()
        key = (st.st_mtime, st.st_size)
        with self._lock:
            cached = self._cache.get(path)
            if cached and cached[0] == key:
                return dict(cached[1])
        counts: dict[str, int] = {}
        meta: dict[str, Any] = {}
        first = last = None
        error = None
        try:
            for topic, log_ns, msg in read_messages(path):
                counts[topic] = counts.get(topic, 0) + 1
                if topic == topics.META and not meta:
                    meta = msg
                first = log_ns if first is None else first
                last = log_ns
        except Exception as exc:  # noqa: BLE001 - a foreign or damaged file is listed with its error
            error = f"{type(exc).__name__}: {exc}"
        out = {"id": path.stem, "name": meta.get("name", path.stem.rsplit("-", 1)[0]), "kind": meta.get("kind"),
               "file": path.name, "bytes": st.st_size, "modified": st.st_mtime, "complete": is_complete(path),
               "messages": counts, "duration_s": round((last - first) / 1e9, 3) if first is not None else 0.0,
               "model_id": meta.get("model_id"), "started": meta.get("started"), "error": error}
        with self._lock:
            self._cache[path] = (key, out)
        return dict(out)

    def list(self) -> list[dict[str, Any]]:
        out = []
        for rec_id in self.ids():
            try:
                out.append(self.summary(rec_id))
            except RecordingNotFound:  # deleted meanwhile
                continue
        return sorted(out, key=lambda s: s["modified"], reverse=True)

    def delete(self, rec_id: str) -> None:
        path = self.path_of(rec_id)
        path.unlink()
        with self._lock:
            self._cache.pop(path, None)

    def repair_all(self, skip: Iterable[str] = ()) -> list[str]:
        """Repair every crashed recording except those in progress (`skip`); returns the repaired ids."""
        skipped = set(skip)
        repaired = []
        for rec_id in self.ids():
            if rec_id in skipped:
                continue
            try:
                if repair(self.directory / f"{rec_id}.mcap"):
                    repaired.append(rec_id)
            except (OSError, ValueError):
                continue
        return repaired
