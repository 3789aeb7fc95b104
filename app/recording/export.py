"""What every export of recordings shares (app.recording.lerobot_export, app.recording.ros2bag_export): which
recordings are refused and how that is said, where a recording id is looked up, the output folder written in
one step, and the archive the API and the console answer with.

- A recording is refused (`ExportError`, naming it) when it is missing, not MCAP, incomplete (still being
  written, or its server died and it is not repaired yet), cut short by a crash (repaired, without its last
  moments and summary: refused unless `allow_partial`), not made by embody (no /meta), or of a robot other than
  the export's.
- The output folder must not exist, or be empty (nothing is overwritten); everything is written into a temporary
  folder beside it and renamed into place at the end, so a failed export leaves nothing there.
"""

from __future__ import annotations

import io
import math
import os
import shutil
import struct
import tarfile
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Final

from app.core.errors import EmbodyError, UnknownRobotError
from app.recording import topics
from app.recording.store import RecordingNotFound, RecordingStore, is_complete, is_mcap
from app.robots.description import RobotDescription, get_robot

#: The archives the API and the console answer with, and their media types.
ARCHIVE_FORMATS: Final = {"zip": "application/zip", "tar.gz": "application/gzip"}


class ExportError(EmbodyError, ValueError):
    """A recording that cannot be exported, or an output folder that cannot be written."""


def _footer_has_summary(path: Path) -> bool:
    """Whether a complete MCAP file ends with a summary: a recorder that stopped writes one; the repair of a
    recording cut by a crash (app.recording.store.repair) appends a footer without one."""
    with open(path, "rb") as fh:
        fh.seek(max(0, path.stat().st_size - 8 - 29))
        tail = fh.read()
    (summary_start,) = struct.unpack_from("<Q", tail, 9)
    return summary_start != 0


def check_recording(path: Path, allow_partial: bool = False) -> bool:
    """Refuse a file that is not a whole recording (see the module docstring); True when it is the complete part
    of a recording cut short by a crash (accepted with `allow_partial` only)."""
    name = path.stem
    if not path.is_file():
        raise ExportError(f"{path}: no such recording")
    if not is_mcap(path):
        raise ExportError(f"{name}: not an MCAP recording (no MCAP magic bytes)")
    if not is_complete(path):
        raise ExportError(f"{name}: the recording is incomplete (no MCAP footer): it is still being written, or the "
                          "server writing it stopped without closing it (a crash); the server repairs such a file "
                          "when it next starts")
    if not _footer_has_summary(path):
        if not allow_partial:
            raise ExportError(f"{name}: the recording was cut short by a crash (repaired, without its last moments "
                              "and summary); export it anyway with --allow-partial")
        return True
    return False


def require_meta(name: str, meta: dict[str, Any] | None) -> dict[str, Any]:
    """A recording's /meta record; refused when it has none (not a recording made by embody)."""
    if meta is None:
        raise ExportError(f"{name}: no {topics.META} record: not a recording made by embody")
    return meta


def recording_robot(name: str, meta: dict[str, Any], robot: str | None, what: str) -> RobotDescription:
    """The description of the robot a recording (its /meta record) is of; refused when it is not `robot` (the
    export's, when given: one `what` holds one robot), or when it is not registered."""
    rec_robot = meta.get("robot")
    if robot is not None and rec_robot != robot:
        raise ExportError(f"{name}: a recording of robot {rec_robot!r}, the {what} is of {robot!r}: one {what} holds "
                          "one robot")
    try:
        return get_robot(str(rec_robot))
    except UnknownRobotError as exc:
        raise ExportError(f"{name}: {exc}") from None


def vector(value: Any, n: int, where: str, name: str) -> list[float]:
    """A message's field that must be `n` finite numbers, as floats; refused naming the message and field."""
    if not (isinstance(value, list) and len(value) == n
            and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ExportError(f"{where}: field {name!r} must be {n} finite numbers, got {value!r:.80}")
    return [float(v) for v in value]


def check_names(names: Sequence[str]) -> None:
    """Refuse recordings given twice (two paths with one file name): each is one episode or one bag."""
    if len(set(names)) != len(names):
        raise ExportError(f"a recording is named twice: {', '.join(sorted({n for n in names if names.count(n) > 1}))}")


def check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExportError(f"{out} exists and is not an empty folder: choose another --out (nothing is overwritten)")


def write_folder(out: Path, fill: Callable[[Path], None]) -> None:
    """Create the folder `out` in one step: `fill` writes into a temporary folder beside it, which is then
    renamed to `out` (an empty `out` is replaced); on any failure the temporary folder is removed."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        fill(tmp)
        os.chmod(tmp, 0o755)
        check_out(out)
        if out.is_dir():
            out.rmdir()
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def resolve_recording(ref: str, directory: Path) -> Path:
    """A recording's id (a file stem in `directory`, `.mcap` optional) or an MCAP file's path."""
    path = Path(ref)
    if path.suffix == ".mcap" and path.is_file():
        return path
    try:
        return RecordingStore(directory).path_of(ref)
    except RecordingNotFound:
        raise ExportError(f"{ref}: no such MCAP file, and no recording of that id in {directory}") from None


def check_archive(archive: str) -> None:
    if archive not in ARCHIVE_FORMATS:
        raise ExportError(f"archive {archive!r} is unknown; archives: {', '.join(ARCHIVE_FORMATS)}")


def archive_folder(root: Path, name: str, archive: str = "zip") -> bytes:
    """The folder `root` as an archive (`ARCHIVE_FORMATS`) holding it as one folder `name/`."""
    check_archive(archive)
    buf = io.BytesIO()
    if archive == "zip":
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for p in sorted(p for p in root.rglob("*") if p.is_file()):
                zf.write(p, f"{name}/{p.relative_to(root).as_posix()}")
    else:
        with tarfile.open(fileobj=buf, mode="w:gz") as tf:
            tf.add(root, arcname=name)
    return buf.getvalue()
