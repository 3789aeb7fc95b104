"""What Foxglove's 3D panel needs to show a recording: `/tf` (foxglove.FrameTransforms) and `/scene`
(foxglove.SceneUpdate), JSON-encoded with Foxglove's own published JSON schemas.

The schemas in `foxglove_schemas/` are Foxglove's, copied unchanged from the registry's `@foxglove/schemas`
package (npm, version 2.1.0, `dist/jsonschema/index.js`; the Python `foxglove-sdk` ships only protobuf
schemas). To refresh them: `npm pack @foxglove/schemas@VERSION`, unpack, and write
`require("./dist/jsonschema/index.js").FrameTransforms` (and `.SceneUpdate`) as JSON into that folder.

Frames (all in metres, the robot's base frame as the root):

- every link of the measured arm, each as a child of the base frame (its pose from forward kinematics of the
  measured joints);
- `operator`: the person standing beside the robot (on its right, facing +x like the robot, chest at `CHEST`), in
  ISB axes (x forward, y up, z to the right); under it the right arm's segments `operator/shoulder_girdle`,
  `operator/upper_arm`, `operator/forearm`, `operator/hand`, each rotated from its parent by its joint's three
  angles as the Xsens MVN joint angles define them (Euler ZXY: flexion z, then abduction x, then rotation y;
  abduction of the girdle, shoulder and elbow is a rotation about -x, the wrist's ulnar deviation about +x, as in
  app/console/human.py).

The scene: one entity per arm link (a cylinder from the link's origin to the next link's, locked to the link's
frame, so it moves with `/tf`), one per operator segment, one per enabled object of the workcell
(`app.robots.workcell`, the one definition of the table and the keep-out volumes: `workcell/<name>`, a box, sphere
or cylinder as itself, a plane as a thin slab under its surface; opaque when it lies wholly below the mounting
plane, as the table does, translucent otherwise, as the operator's keep-out box) and the targets the caller passes
(boxes in the base frame). The workcell is read at every scene message, so a change to it (`PUT /api/scene`) shows
within a second; an object that left it is deleted from the panel.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Final

import numpy as np
import pinocchio as pin

from app.operator.angles import index
from app.robots import workcell
from app.robots.kinematics import Kinematics

SCHEMA_DIR: Final = Path(__file__).with_name("foxglove_schemas")
FRAME_TRANSFORMS: Final = "foxglove.FrameTransforms"
SCENE_UPDATE: Final = "foxglove.SceneUpdate"

OPERATOR_FRAME: Final = "operator"
#: Height of the operator's chest (the girdle's root) above the floor (m).
CHEST_HEIGHT: Final = 1.45
#: Where the operator's chest is, in the base frame: above the workcell's operator spot (beside the table, on the
#: arm's right, -y), where the filter keeps the arm out.
CHEST: Final = (*workcell.OPERATOR_SPOT, workcell.FLOOR_Z + CHEST_HEIGHT)
#: ISB axes (x forward, y up, z right) to the base frame's (x forward, y left, z up): +90 deg about x (w, x, y, z).
ISB_TO_BASE_WXYZ: Final = (float(np.cos(np.pi / 4)), float(np.sin(np.pi / 4)), 0.0, 0.0)

ARM_RADIUS: Final = 0.04
LIMB_RADIUS: Final = 0.035
ARM_COLOR: Final = (0.55, 0.6, 0.68, 1.0)
OPERATOR_COLOR: Final = (0.93, 0.72, 0.58, 1.0)
TABLE_COLOR: Final = (0.73, 0.69, 0.63, 1.0)  # workcell objects below the mounting plane (the table, a floor)
KEEP_OUT_COLOR: Final = (0.85, 0.35, 0.3, 0.25)  # the others: volumes the arm is kept out of, seen through
#: A workcell plane (a solid half-space) is drawn as a slab this wide and this thick under its surface.
PLANE_EXTENT: Final = 4.0
PLANE_THICKNESS: Final = 0.01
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
    # On Python floats: the recorder's writer calls this for every link of every /tf, and numpy's per-element
    # indexing costs several times the arithmetic (the same IEEE operations either way).
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(r, dtype=float).tolist()
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = (w * w + x * x + y * y + z * z) ** 0.5
    return (w / n, x / n, y / n, z / n)


def joint_rotation(angles_deg: np.ndarray, joint: str, x_sign: float) -> np.ndarray:
    """The rotation of a segment relative to its parent from its joint's Xsens angles (Euler ZXY)."""
    x, y, z = (np.deg2rad(float(angles_deg[index(f"{joint}_{a}")])) for a in "xyz")
    return _rz(z) @ _rx(x_sign * x) @ _ry(y)


def euler_zxy_wxyz(x_deg: float, y_deg: float, z_deg: float, x_sign: float) -> tuple[float, float, float, float]:
    """`joint_rotation`'s rotation as a unit quaternion (w, x, y, z), w >= 0, from the angles themselves: the
    product of the three axis quaternions, Rz(z) Rx(x_sign x) Ry(y), on Python floats."""
    hx, hy, hz = math.radians(x_sign * x_deg) / 2, math.radians(y_deg) / 2, math.radians(z_deg) / 2
    cx, sx, cy, sy, cz, sz = math.cos(hx), math.sin(hx), math.cos(hy), math.sin(hy), math.cos(hz), math.sin(hz)
    # (cz + sz k)(cx + sx i) = cz cx + cz sx i + sz sx j + sz cx k; then times (cy + sy j)
    aw, ax, ay, az = cz * cx, cz * sx, sz * sx, sz * cx
    w, x, y, z = aw * cy - ay * sy, ax * cy - az * sy, aw * sy + ay * cy, az * cy + ax * sy
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return (w, x, y, z)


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


def _entity(log_ns: int, frame: str, entity_id: str, *, cubes: list | None = None, spheres: list | None = None,
            cylinders: list | None = None, texts: list | None = None) -> dict[str, Any]:
    return {"timestamp": stamp(log_ns), "frame_id": frame, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [], "arrows": [], "cubes": cubes or [], "spheres": spheres or [],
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


def top_z(obj: workcell.SceneObject) -> float:
    """The highest point of a workcell object (m, base frame); a plane's is its surface when level (a floor),
    +inf when tilted (a wall's half-space reaches up without end)."""
    r, z = obj.pose.rotation(), obj.pose.xyz[2]
    if isinstance(obj, workcell.Box):
        return z + float(np.abs(r[2]) @ (np.asarray(obj.size) / 2.0))
    if isinstance(obj, workcell.Sphere):
        return z + obj.radius
    if isinstance(obj, workcell.Cylinder):
        c = min(1.0, abs(float(r[2, 2])))
        return z + c * obj.length / 2.0 + obj.radius * math.sqrt(1.0 - c * c)
    return z if r[2, 2] > 1.0 - 1e-9 else math.inf


def workcell_entity(log_ns: int, frame: str, obj: workcell.SceneObject) -> dict[str, Any]:
    """One workcell object as a scene entity in `frame` (the base frame) with its own shape."""
    rot = obj.pose.rotation()
    color = _color(TABLE_COLOR if top_z(obj) <= 1e-6 else KEEP_OUT_COLOR)
    pose = {"position": _vec(obj.pose.xyz), "orientation": _quat(matrix_to_wxyz(rot))}
    entity_id = f"workcell/{obj.name}"
    if isinstance(obj, workcell.Box):
        return _entity(log_ns, frame, entity_id, cubes=[{"pose": pose, "size": _vec(obj.size), "color": color}])
    if isinstance(obj, workcell.Sphere):
        d = 2.0 * obj.radius
        return _entity(log_ns, frame, entity_id, spheres=[{"pose": pose, "size": _vec((d, d, d)), "color": color}])
    if isinstance(obj, workcell.Cylinder):
        d = 2.0 * obj.radius
        return _entity(log_ns, frame, entity_id, cylinders=[{"pose": pose, "size": _vec((d, d, obj.length)),
                                                             "bottom_scale": 1.0, "top_scale": 1.0,
                                                             "color": color}])
    centre = np.asarray(obj.pose.xyz) - rot[:, 2] * PLANE_THICKNESS / 2.0  # the slab lies under the surface
    return _entity(log_ns, frame, entity_id, cubes=[{
        "pose": {"position": _vec(centre), "orientation": pose["orientation"]},
        "size": _vec((PLANE_EXTENT, PLANE_EXTENT, PLANE_THICKNESS)), "color": color}])


class FoxgloveScene:
    """Builds the `/tf` and `/scene` messages of one robot. Not thread-safe (its own kinematics): one per
    recording, used by that recording's writer thread."""

    def __init__(self, description: Any, targets: Sequence[Box] = (),
                 cell: Callable[[], workcell.Scene] = workcell.default_scene) -> None:
        """`cell`: the workcell in use now (the service's `scene`), asked at every scene message."""
        self.kin = Kinematics(description)
        self.base = description.base_frame
        self.links = tuple(name for name in self.kin.link_frames if name != self.base)
        self._link_ids = tuple((name, self.kin.model.getFrameId(name)) for name in self.links)
        self._segment_angles = tuple(tuple(index(f"{seg.joint}_{a}") for a in "xyz") for seg in SEGMENTS)
        self.targets = tuple(targets)
        self.cell = cell
        self._drawn: set[str] = set()  # the workcell entities of the last scene message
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
            model, data = self.kin.model, self.kin.data
            pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
            for name, fid in self._link_ids:
                pose = data.oMf[fid]
                out.append(_transform(log_ns, self.base, name, pose.translation, matrix_to_wxyz(pose.rotation)))
        out.append(_transform(log_ns, self.base, OPERATOR_FRAME, CHEST, ISB_TO_BASE_WXYZ))
        angles = [0.0] * 12 if angles_deg is None else [float(a) for a in angles_deg]
        for seg, (ix, iy, iz) in zip(SEGMENTS, self._segment_angles, strict=True):
            out.append(_transform(log_ns, seg.parent, seg.frame, seg.origin,
                                  euler_zxy_wxyz(angles[ix], angles[iy], angles[iz], seg.x_sign)))
        return {"transforms": out}

    def scene(self, log_ns: int) -> dict[str, Any]:
        """foxglove.SceneUpdate: the arm's links, the operator, the workcell's enabled objects and the targets; the
        workcell objects drawn before and gone since are deleted."""
        entities = [_entity(log_ns, link, f"robot/{link}", cylinders=[_rod((0, 0, 0), end, ARM_RADIUS, ARM_COLOR)])
                    for link, end in self.rods.items() if np.linalg.norm(end) > 1e-6]
        entities.append(_entity(log_ns, OPERATOR_FRAME, "operator/trunk",
                                cylinders=[_rod((0, 0, 0), TRUNK_END, 0.12, OPERATOR_COLOR)]))
        entities += [_entity(log_ns, seg.frame, seg.frame, cylinders=[_rod((0, 0, 0), seg.end, LIMB_RADIUS,
                                                                           OPERATOR_COLOR)])
                     for seg in SEGMENTS]
        cell = [workcell_entity(log_ns, self.base, obj) for obj in self.cell().enabled()]
        drawn = {e["id"] for e in cell}
        deletions = [{"timestamp": stamp(log_ns), "type": 0, "id": gone} for gone in sorted(self._drawn - drawn)]
        self._drawn = drawn
        entities += cell
        entities += [_entity(log_ns, self.base, f"target/{i + 1}", cubes=[_cube(box)])
                     for i, box in enumerate(self.targets)]
        return {"deletions": deletions, "entities": entities}
