"""What Foxglove's 3D panel needs to show a recording: `/tf` (foxglove.FrameTransforms) and `/scene`
(foxglove.SceneUpdate), JSON-encoded with Foxglove's own published JSON schemas.

The schemas in `foxglove_schemas/` are Foxglove's, copied unchanged from the registry's `@foxglove/schemas`
package (npm, version 2.1.0, `dist/jsonschema/index.js`; the Python `foxglove-sdk` ships only protobuf
schemas). To refresh them: `npm pack @foxglove/schemas@VERSION`, unpack, and write
`require("./dist/jsonschema/index.js").FrameTransforms` (and `.SceneUpdate`) as JSON into that folder.

Frames (all in metres, the robot's base frame as the root):

- every link of the measured arm, each as a child of the base frame (its pose from forward kinematics of the
  measured joints);
- `operator`: the person standing beside the robot (on its left, facing +x like the robot, chest at `CHEST`), in
  ISB axes (x forward, y up, z to the right); under it the right arm's segments `operator/shoulder_girdle`,
  `operator/upper_arm`, `operator/forearm`, `operator/hand`, each rotated from its parent by its joint's three
  angles as the Xsens MVN joint angles define them (Euler ZXY: flexion z, then abduction x, then rotation y;
  abduction of the girdle, shoulder and elbow is a rotation about -x, the wrist's ulnar deviation about +x, as in
  app/console/human.py).

The scene: one entity per arm link (a cylinder from the link's origin to the next link's, locked to the link's
frame, so it moves with `/tf`), one per operator segment, the work table (`work_table()`: top at z = 0, 0.6 m
either side of the base) and the targets the caller passes (boxes in the base frame).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Final

import numpy as np

from app.operator.angles import index
from app.robots.kinematics import Kinematics

SCHEMA_DIR: Final = Path(__file__).with_name("foxglove_schemas")
FRAME_TRANSFORMS: Final = "foxglove.FrameTransforms"
SCENE_UPDATE: Final = "foxglove.SceneUpdate"

OPERATOR_FRAME: Final = "operator"
#: Where the operator's chest (the girdle's root) is, in the base frame: beside the robot, on its left.
CHEST: Final = (-0.2, 1.05, 0.65)
#: ISB axes (x forward, y up, z right) to the base frame's (x forward, y left, z up): +90 deg about x (w, x, y, z).
ISB_TO_BASE_WXYZ: Final = (float(np.cos(np.pi / 4)), float(np.sin(np.pi / 4)), 0.0, 0.0)

ARM_RADIUS: Final = 0.04
LIMB_RADIUS: Final = 0.035
ARM_COLOR: Final = (0.55, 0.6, 0.68, 1.0)
OPERATOR_COLOR: Final = (0.93, 0.72, 0.58, 1.0)
TABLE_COLOR: Final = (0.73, 0.69, 0.63, 1.0)
TARGET_COLOR: Final = (0.2, 0.6, 0.3, 0.6)


@dataclass(frozen=True)
class Segment:
    """One segment of the operator's right arm: its frame, its parent, where it starts in the parent's frame,
    the joint (Xsens name prefix) that turns it, the sign of that joint's x angle, and its far end."""

    frame: str
    parent: str
    origin: tuple[float, float, float]
    joint: str
    x_sign: float
    end: tuple[float, float, float]


#: The right arm, sternum to hand, in ISB axes (segment lengths of an adult of about 1.75 m).
SEGMENTS: Final = (
    Segment("operator/shoulder_girdle", OPERATOR_FRAME, (0.0, 0.0, 0.0), "jRightT4Shoulder", -1.0, (0.0, 0.0, 0.18)),
    Segment("operator/upper_arm", "operator/shoulder_girdle", (0.0, 0.0, 0.18), "jRightShoulder", -1.0,
            (0.0, -0.30, 0.0)),
    Segment("operator/forearm", "operator/upper_arm", (0.0, -0.30, 0.0), "jRightElbow", -1.0, (0.0, -0.26, 0.0)),
    Segment("operator/hand", "operator/forearm", (0.0, -0.26, 0.0), "jRightWrist", 1.0, (0.0, -0.09, 0.0)),
)
#: The trunk, drawn in the operator frame: from the chest down to the hips.
TRUNK_END: Final = (0.0, -0.5, 0.0)


@dataclass(frozen=True)
class Box:
    """A box in the base frame: centre, orientation (w, x, y, z), size (m) and colour (r, g, b, a in 0..1)."""

    name: str
    xyz: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    size: tuple[float, float, float]
    color: tuple[float, float, float, float]


def work_table() -> Box:
    """The table the arm stands on: its top at z = 0 (the base), 0.6 m either side of the base, down to the floor
    (the console's table height)."""
    height = 0.75
    return Box("work table", (0.0, 0.0, -height / 2), (1.0, 0.0, 0.0, 0.0), (1.2, 1.2, height), TABLE_COLOR)


def target_boxes(targets: Iterable[Any]) -> tuple[Box, ...]:
    """The experiment's targets (app.console.targets.Target: name, centre, rotation, half_size, depth) as boxes
    whose face lies on the target surface."""
    boxes = []
    for t in targets:
        rot = np.asarray(t.rotation, dtype=float)
        centre = np.asarray(t.centre, dtype=float) - rot[:, 2] * t.depth / 2  # the box lies behind the surface
        boxes.append(Box(t.name, tuple(centre.tolist()), matrix_to_wxyz(rot),
                         (2 * t.half_size, 2 * t.half_size, t.depth), TARGET_COLOR))
    return tuple(boxes)


@cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's JSON schema of a message (`foxglove.FrameTransforms`, `foxglove.SceneUpdate`)."""
    path = SCHEMA_DIR / f"{name.removeprefix('foxglove.')}.json"
    return json.loads(path.read_text())


# -- small geometry -----------------------------------------------------------------------------------------------
def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrix_to_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """A rotation matrix as a unit quaternion (w, x, y, z), w >= 0 (Shepperd's method: the largest of the four
    computed from the diagonal, the rest from the off-diagonal terms)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    w, x, y, z = (float(v) for v in q)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = (w * w + x * x + y * y + z * z) ** 0.5
    return (w / n, x / n, y / n, z / n)


def joint_rotation(angles_deg: np.ndarray, joint: str, x_sign: float) -> np.ndarray:
    """The rotation of a segment relative to its parent from its joint's Xsens angles (Euler ZXY)."""
    x, y, z = (np.deg2rad(float(angles_deg[index(f"{joint}_{a}")])) for a in "xyz")
    return _rz(z) @ _rx(x_sign * x) @ _ry(y)


def _z_to(d: np.ndarray) -> tuple[float, float, float, float]:
    """The rotation (w, x, y, z) that turns +z onto the direction of `d`."""
    d = np.asarray(d, dtype=float) / np.linalg.norm(d)
    w = 1.0 + d[2]
    if w < 1e-9:  # d is -z: half a turn about x
        return (0.0, 1.0, 0.0, 0.0)
    q = np.array([w, -d[1], d[0], 0.0])  # (1 + z.d, z x d)
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# -- messages -----------------------------------------------------------------------------------------------------
def stamp(log_ns: int) -> dict[str, int]:
    return {"sec": int(log_ns) // 1_000_000_000, "nsec": int(log_ns) % 1_000_000_000}


def _vec(v: Sequence[float]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(wxyz: Sequence[float]) -> dict[str, float]:
    return {"x": float(wxyz[1]), "y": float(wxyz[2]), "z": float(wxyz[3]), "w": float(wxyz[0])}


def _color(rgba: Sequence[float]) -> dict[str, float]:
    return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}


def _transform(log_ns: int, parent: str, child: str, xyz: Sequence[float], wxyz: Sequence[float]) -> dict[str, Any]:
    return {"timestamp": stamp(log_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": _vec(xyz), "rotation": _quat(wxyz)}


def _entity(log_ns: int, frame: str, entity_id: str, *, cubes: list | None = None,
            cylinders: list | None = None, texts: list | None = None) -> dict[str, Any]:
    return {"timestamp": stamp(log_ns), "frame_id": frame, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [], "arrows": [], "cubes": cubes or [], "spheres": [],
            "cylinders": cylinders or [], "lines": [], "triangles": [], "texts": texts or [], "models": []}


def _rod(start: Sequence[float], end: Sequence[float], radius: float, rgba: Sequence[float]) -> dict[str, Any]:
    """A cylinder from `start` to `end` (in its entity's frame)."""
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.linalg.norm(b - a))
    return {"pose": {"position": _vec((a + b) / 2), "orientation": _quat(_z_to(b - a) if length > 0 else
                                                                         (1.0, 0.0, 0.0, 0.0))},
            "size": {"x": 2 * radius, "y": 2 * radius, "z": length}, "bottom_scale": 1.0, "top_scale": 1.0,
            "color": _color(rgba)}


def _cube(box: Box) -> dict[str, Any]:
    return {"pose": {"position": _vec(box.xyz), "orientation": _quat(box.quat_wxyz)}, "size": _vec(box.size),
            "color": _color(box.color)}


class FoxgloveScene:
    """Builds the `/tf` and `/scene` messages of one robot. Not thread-safe (its own kinematics): one per
    recording, used by that recording's writer thread."""

    def __init__(self, description: Any, targets: Sequence[Box] = ()) -> None:
        self.kin = Kinematics(description)
        self.base = description.base_frame
        self.links = tuple(name for name in self.kin.link_frames if name != self.base)
        self.targets = tuple(targets)
        # Each link's rod: from its origin to the next link's origin, in its own frame (fixed by the URDF: the
        # next joint turns about its own origin).
        poses = self.kin.link_poses(np.asarray(description.start, dtype=float))
        chain = (self.base, *self.links)
        self.rods: dict[str, tuple[float, float, float]] = {}
        for link, child in zip(chain[:-1], chain[1:], strict=True):
            rel = poses[link].inverse() * poses[child]
            self.rods[link] = tuple(float(v) for v in rel.translation)

    def transforms(self, log_ns: int, q: Sequence[float] | None, angles_deg: Sequence[float] | None
                   ) -> dict[str, Any]:
        """foxglove.FrameTransforms: the measured arm's links (when `q` is known) and the operator's segments
        (their rest pose until the first operator frame)."""
        out = []
        if q is not None:
            for name, pose in self.kin.link_poses(np.asarray(q, dtype=float)).items():
                if name != self.base:
                    out.append(_transform(log_ns, self.base, name, pose.translation,
                                          matrix_to_wxyz(pose.rotation)))
        out.append(_transform(log_ns, self.base, OPERATOR_FRAME, CHEST, ISB_TO_BASE_WXYZ))
        angles = np.zeros(12) if angles_deg is None else np.asarray(angles_deg, dtype=float)
        for seg in SEGMENTS:
            out.append(_transform(log_ns, seg.parent, seg.frame, seg.origin,
                                  matrix_to_wxyz(joint_rotation(angles, seg.joint, seg.x_sign))))
        return {"transforms": out}

    def scene(self, log_ns: int) -> dict[str, Any]:
        """foxglove.SceneUpdate: the arm's links, the operator, the work table and the targets."""
        entities = [_entity(log_ns, link, f"robot/{link}", cylinders=[_rod((0, 0, 0), end, ARM_RADIUS, ARM_COLOR)])
                    for link, end in self.rods.items() if np.linalg.norm(end) > 1e-6]
        entities.append(_entity(log_ns, OPERATOR_FRAME, "operator/trunk",
                                cylinders=[_rod((0, 0, 0), TRUNK_END, 0.12, OPERATOR_COLOR)]))
        entities += [_entity(log_ns, seg.frame, seg.frame, cylinders=[_rod((0, 0, 0), seg.end, LIMB_RADIUS,
                                                                           OPERATOR_COLOR)])
                     for seg in SEGMENTS]
        entities.append(_entity(log_ns, self.base, "work_table", cubes=[_cube(work_table())]))
        entities += [_entity(log_ns, self.base, f"target/{i + 1}", cubes=[_cube(box)])
                     for i, box in enumerate(self.targets)]
        return {"deletions": [], "entities": entities}
