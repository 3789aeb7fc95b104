"""`read_motion_file(path)`: one entry point for every motion file format, picked by content, then extension.

Content wins over the extension (a `.txt` BVH or a renamed recording still reads); the extension decides only
when the first bytes say nothing (CSV has no signature).

    MCAP   magic bytes 89 'MCAP0' 0D 0A          app.sources.mcap_source
    BVH    first word HIERARCHY                   app.sources.bvh
    MVNX   XML whose root element is <mvnx>        app.sources.mvnx
    CSV    a header line naming a time column      app.sources.csv_source
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from app.core.errors import FormatError
from app.recording.store import MAGIC as MCAP_MAGIC
from app.sources.bvh import read_bvh
from app.sources.csv_source import TIME_COLUMNS, read_csv
from app.sources.mcap_source import read_mcap
from app.sources.mvnx import read_mvnx
from app.sources.track import MotionTrack

FORMATS = ("mcap", "bvh", "mvnx", "csv")
EXTENSIONS = {".mcap": "mcap", ".bvh": "bvh", ".mvnx": "mvnx", ".xml": "mvnx", ".csv": "csv", ".txt": "csv"}


def detect_format(path: str | Path) -> str:
    """The format name of a file (one of FORMATS); FormatError when neither content nor extension tells."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(4096)
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff \t\r\n")
    if text[:9].upper() == "HIERARCHY":
        return "bvh"
    if text.startswith("<") and "<mvnx" in text:
        return "mvnx"
    first_line = text.splitlines()[0] if text else ""
    if {c.strip().lower() for c in first_line.split(",")} & set(TIME_COLUMNS):
        return "csv"
    ext = EXTENSIONS.get(path.suffix.lower())
    if ext is not None:
        return ext
    raise FormatError(f"{path}: unknown motion file format; readable: MCAP recordings (.mcap), BVH (.bvh), "
                      f"Xsens MVNX (.mvnx), CSV with a time column and the 12 angle names (.csv)")


def _reader(fmt: str) -> Callable[[Path], MotionTrack]:
    readers: dict[str, Callable[[Path], MotionTrack]] = {
        "mcap": read_mcap, "bvh": read_bvh, "mvnx": read_mvnx, "csv": read_csv}
    if fmt not in readers:
        raise FormatError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
    return readers[fmt]


def read_motion_file(path: str | Path, fmt: str | None = None) -> MotionTrack:
    """Read any supported motion file as a MotionTrack (`fmt` forces a format instead of detecting it)."""
    path = Path(path)
    return _reader(fmt or detect_format(path))(path)
