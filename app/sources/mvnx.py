"""Xsens MVNX files (the XML export of MVN Analyze/Animate, version 4 and the versions before it).

What is read: `<subject frameRate=...>`, the joint labels of `<joints>` (the four right-arm joints are located by
name, not by assumed position, because an export can hold another body configuration), and for each
`<frame type="normal">` its `jointAngle` (three Euler ZXY angles in degrees per joint, in `<joints>` order) and its
`time` attribute (milliseconds since the start of the recording). The `identity`, `tpose`, `tpose-isb` (and any
other non-normal calibration) frames are skipped. A frame without `time` gets `index / frameRate`.

The file is parsed incrementally (xml.etree iterparse), so hour-long exports do not have to fit in memory twice.
A file without `<joints>` (very old exports) falls back to the standard MVN joint order, and the track says so.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from app.core.errors import FormatError
from app.operator.angles import JOINTS, MVNX_SLICE, N_ANGLES
from app.sources.track import MotionTrack

SKIPPED_FRAME_TYPES = ("identity", "tpose", "tpose-isb")


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def read_mvnx(path: str | Path) -> MotionTrack:
    """Read the right-arm joint angles of an MVNX export; FormatError names the frame or element at fault."""
    path = Path(path)
    version = frame_rate = None
    joint_labels: list[str] = []
    columns: np.ndarray | None = None
    times: list[float] = []
    rows: list[np.ndarray] = []
    skipped: dict[str, int] = {}
    notes: list[str] = []
    n_normal = 0
    in_joints = False
    try:
        for event, elem in ET.iterparse(path, events=("start", "end")):
            tag = _local(elem.tag)
            if event == "start":
                if tag == "mvnx":
                    version = elem.get("version")
                elif tag == "subject" and elem.get("frameRate"):
                    try:
                        frame_rate = float(elem.get("frameRate", ""))
                    except ValueError:
                        raise FormatError(f"{path}: <subject frameRate={elem.get('frameRate')!r}> is not a number") from None
                elif tag == "joints":
                    in_joints = True
                continue
            if tag == "joints":
                in_joints = False
            elif tag == "joint" and in_joints and elem.get("label"):
                joint_labels.append(elem.get("label", ""))
            elif tag == "frame":
                kind = elem.get("type", "normal")
                if kind != "normal":
                    skipped[kind] = skipped.get(kind, 0) + 1
                    elem.clear()
                    continue
                where = f"{path}: frame index={elem.get('index', n_normal)!r} (normal frame {n_normal})"
                if columns is None:
                    columns = _right_arm_columns(joint_labels, path, notes)
                ja = next((c for c in elem if _local(c.tag) == "jointAngle"), None)
                if ja is None or not (ja.text or "").strip():
                    raise FormatError(f"{where} has no <jointAngle>")
                try:
                    values = np.array(ja.text.split(), dtype=float)
                except ValueError:
                    raise FormatError(f"{where}: <jointAngle> holds something that is not a number") from None
                need = 3 * len(joint_labels) if joint_labels else MVNX_SLICE.stop
                if values.size < need or values.size % 3:
                    raise FormatError(f"{where}: <jointAngle> has {values.size} values, expected {need} "
                                      f"(3 per joint of <joints>)")
                row = values[columns]
                if not np.all(np.isfinite(row)):
                    raise FormatError(f"{where}: a right-arm joint angle is not finite")
                rows.append(row)
                if elem.get("time") is not None:
                    try:
                        times.append(float(elem.get("time", "")) / 1000.0)
                    except ValueError:
                        raise FormatError(f"{where}: time={elem.get('time')!r} is not a number of ms") from None
                else:
                    times.append(float("nan"))
                n_normal += 1
                elem.clear()
    except ET.ParseError as exc:
        raise FormatError(f"{path}: not well-formed XML at line {exc.position[0]}, column {exc.position[1]}") from None
    if version is None:
        raise FormatError(f"{path}: no <mvnx> root element (is this an MVNX file?)")
    if not rows:
        raise FormatError(f"{path}: no normal frames (skipped: {skipped or 'none'})")
    t = np.asarray(times)
    rate = frame_rate or 0.0
    if np.isnan(t).any():
        if not rate:
            raise FormatError(f"{path}: frames without a time attribute and no <subject frameRate>")
        t = np.arange(len(rows)) / rate
        notes.append("frames carry no time attribute: times are index / frameRate")
    if not rate:
        steps = np.diff(t)
        rate = float(1.0 / np.median(steps[steps > 0])) if np.any(steps > 0) else 60.0
    angles = np.vstack(rows).reshape(-1, N_ANGLES)
    skipped_txt = ", ".join(f"{n} {k}" for k, n in skipped.items()) or "none"
    return MotionTrack(t, angles, rate, f"MVNX v{version} {path} ({len(rows)} frames at {rate:g} Hz; "
                       f"skipped {skipped_txt})", tuple(notes))


def _right_arm_columns(labels: list[str], path: Path, notes: list[str]) -> np.ndarray:
    """Indices into a frame's jointAngle vector of the 12 angles, found by joint label."""
    if not labels:
        notes.append("no <joints> in the file: assumed the standard MVN joint order (values 18..29)")
        return np.arange(MVNX_SLICE.start, MVNX_SLICE.stop)
    missing = [j for j in JOINTS if j not in labels]
    if missing:
        raise FormatError(f"{path}: <joints> lacks {', '.join(missing)}; it has {', '.join(labels)}")
    return np.array([3 * labels.index(j) + k for j in JOINTS for k in range(3)])
