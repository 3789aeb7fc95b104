"""CSV motion files: a header row with a time column and the 12 angle columns by name.

    t,jRightT4Shoulder_x,jRightT4Shoulder_y,...,jRightWrist_z
    0.000,-12.3,1.4,...

The time column may be called `t`, `time`, `time_s` or `timestamp` (seconds); the angle columns are the
app.operator.angles.ANGLE_NAMES, in any order, in degrees; other columns are ignored (a spreadsheet export often
carries more). Lines starting with `#` and blank lines are skipped. Errors name the line and the column.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from app.core.errors import FormatError
from app.operator.angles import ANGLE_NAMES, N_ANGLES
from app.sources.track import MotionTrack, nominal_rate

TIME_COLUMNS = ("t", "time", "time_s", "timestamp")


def _header_columns(header: list[str], where: str) -> tuple[int, list[int]]:
    names = [h.strip() for h in header]
    lowered = [n.lower() for n in names]
    time_col = next((lowered.index(c) for c in TIME_COLUMNS if c in lowered), None)
    if time_col is None:
        raise FormatError(f"{where}: no time column; the header needs one of {', '.join(TIME_COLUMNS)} "
                          f"(found: {', '.join(names) or 'nothing'})")
    missing = [a for a in ANGLE_NAMES if a not in names]
    if missing:
        raise FormatError(f"{where}: the header lacks the angle column(s) {', '.join(missing)}; "
                          f"a CSV needs all 12: {', '.join(ANGLE_NAMES)}")
    dup = sorted({n for n in names if names.count(n) > 1 and (n in ANGLE_NAMES or n.lower() in TIME_COLUMNS)})
    if dup:
        raise FormatError(f"{where}: column(s) {', '.join(dup)} appear more than once")
    return time_col, [names.index(a) for a in ANGLE_NAMES]


def read_csv(path: str | Path) -> MotionTrack:
    """Read a CSV motion file; FormatError names the line and column of anything that is not a number."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    rows = [(n, r) for n, r in enumerate(csv.reader(text.splitlines()), start=1)
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise FormatError(f"{path}: empty CSV (expected a header with a time column and the 12 angle names)")
    header_line, header = rows[0]
    time_col, angle_cols = _header_columns(header, f"{path} line {header_line}")
    times: list[float] = []
    angles = np.empty((len(rows) - 1, N_ANGLES))
    for k, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise FormatError(f"{path} line {line}: {len(row)} fields, the header has {len(header)}")
        try:
            times.append(float(row[time_col]))
        except ValueError:
            raise FormatError(f"{path} line {line}, column {header[time_col].strip()!r}: "
                              f"{row[time_col]!r} is not a number") from None
        for j, col in enumerate(angle_cols):
            try:
                angles[k, j] = float(row[col])
            except ValueError:
                raise FormatError(f"{path} line {line}, column {ANGLE_NAMES[j]!r}: {row[col]!r} is not a number") from None
            if not np.isfinite(angles[k, j]):
                raise FormatError(f"{path} line {line}, column {ANGLE_NAMES[j]!r}: {row[col]!r} is not finite")
    if not times:
        raise FormatError(f"{path}: a header but no data lines")
    t = np.asarray(times)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise FormatError(f"{path} line {rows[1 + bad[0]][0]}: time {t[bad[0]]} is not finite")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        line = rows[2 + back[0]][0]
        raise FormatError(f"{path} line {line}: time goes backwards ({t[back[0]]:g} -> {t[back[0] + 1]:g} s)")
    rate = nominal_rate(t) or 60.0
    return MotionTrack(t, angles, rate, f"CSV {path} ({len(t)} frames)")
