"""The workcell: the fixed objects around the arm that the safety filter keeps it away from.

A scene is a small validated document (JSON; `GET`/`PUT /api/scene`, `embody serve --scene FILE`):

    {"objects": [{"name": "table", "shape": "box", "size": [1.4, 1.4, 0.04],
                  "pose": {"xyz": [0, 0, -0.02], "rpy": [0, 0, 0]}}, ...]}

Shapes (sizes in metres, poses in the arm's base frame, `rpy` in radians as URDF's fixed-axis XYZ):
`box` (`size`: full extents along its x, y, z), `sphere` (`radius`), `cylinder` (`radius`, `length` along its
z), `plane` (the solid half-space below the xy plane of its pose: a floor or a wall). Every object has a unique
`name` (letters, digits, `_`, `.`, `-`) and `enabled` (default true; a disabled object is kept but not
checked). Numbers must be finite; sizes positive and at most `MAX_SIZE`; at most `MAX_OBJECTS` objects.

The default (`default_scene`): the table the arm is mounted on, its top the base's mounting plane (z = 0),
reaching 0.7 m from the base in every direction, and the space the operator stands in beside it (on the arm's
-y side, facing it) as a keep-out box.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from app.core.atomic import write_bytes_atomic
from app.core.errors import FormatError
from app.robots import collision_kernel as ck

MAX_OBJECTS = 64
MAX_SIZE = 100.0  # m
MAX_COORDINATE = 100.0  # m

Finite = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Size = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=MAX_SIZE)]
Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class Pose(_Strict):
    xyz: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)
    rpy: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)

    @field_validator("xyz", "rpy", mode="before")
    @classmethod
    def _list_to_tuple(cls, v: object) -> object:
        return tuple(v) if isinstance(v, list) else v

    def rotation(self) -> np.ndarray:
        r, p, y = self.rpy
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                         [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                         [-sp, cp * sr, cp * cr]])


class _Object(_Strict):
    name: Name
    pose: Pose = Pose()
    enabled: bool = True


class Box(_Object):
    shape: Literal["box"]
    size: tuple[Size, Size, Size]

    @field_validator("size", mode="before")
    @classmethod
    def _list_to_tuple(cls, v: object) -> object:
        return tuple(v) if isinstance(v, list) else v


class Sphere(_Object):
    shape: Literal["sphere"]
    radius: Size


class Cylinder(_Object):
    shape: Literal["cylinder"]
    radius: Size
    length: Size


class Plane(_Object):
    shape: Literal["plane"]


SceneObject = Annotated[Box | Sphere | Cylinder | Plane, Field(discriminator="shape")]


class Scene(_Strict):
    objects: list[SceneObject] = Field(default_factory=list, max_length=MAX_OBJECTS)

    @field_validator("objects")
    @classmethod
    def _unique_names(cls, objects: list[SceneObject]) -> list[SceneObject]:
        seen: set[str] = set()
        for o in objects:
            if o.name in seen:
                raise ValueError(f"two objects are named {o.name!r}; names must be unique")
            seen.add(o.name)
        return objects

    def enabled(self) -> list[SceneObject]:
        return [o for o in self.objects if o.enabled]

    def pack(self) -> np.ndarray:
        """The enabled objects as the kernel's (o, OBJECT_COLS) array (`app.robots.collision_kernel`)."""
        rows = []
        for o in self.enabled():
            row = np.zeros(ck.OBJECT_COLS)
            row[1:10] = o.pose.rotation().reshape(9)
            row[10:13] = o.pose.xyz
            if isinstance(o, Box):
                row[0] = ck.BOX
                row[13:16] = np.array(o.size) / 2.0
            elif isinstance(o, Sphere):
                row[0] = ck.SPHERE
                row[13] = o.radius
            elif isinstance(o, Cylinder):
                row[0] = ck.CYLINDER
                row[13], row[14] = o.radius, o.length / 2.0
            else:
                row[0] = ck.PLANE
            rows.append(row)
        return np.ascontiguousarray(np.array(rows, dtype=float).reshape(-1, ck.OBJECT_COLS))


SCENE_ADAPTER = TypeAdapter(Scene)

#: The table: its top is the mounting plane (z = 0); 1.4 m square centred on the base (0.7 m every way).
TABLE_SIZE = (1.4, 1.4, 0.04)
#: The floor, below the mounting plane (m, base frame): the table's top at a standing person's hip.
FLOOR_Z = -0.8
#: Where the operator stands: beside the table on the arm's -y side, floor to head height (m, base frame). The one
#: definition of the person's place: the keep-out box the filter holds the arm out of, and the figures the console
#: and the Foxglove scene draw standing on `OPERATOR_SPOT`.
OPERATOR_MIN = (-0.4, -1.3, FLOOR_Z)
OPERATOR_MAX = (0.6, -0.78, 1.1)
#: The point on the floor the operator stands on (x, y; m, base frame): the keep-out box's centre.
OPERATOR_SPOT = ((OPERATOR_MIN[0] + OPERATOR_MAX[0]) / 2.0, (OPERATOR_MIN[1] + OPERATOR_MAX[1]) / 2.0)


def default_scene() -> Scene:
    centre = tuple((lo + hi) / 2.0 for lo, hi in zip(OPERATOR_MIN, OPERATOR_MAX, strict=True))
    size = tuple(hi - lo for lo, hi in zip(OPERATOR_MIN, OPERATOR_MAX, strict=True))
    return Scene(objects=[
        Box(name="table", shape="box", size=TABLE_SIZE, pose=Pose(xyz=(0.0, 0.0, -TABLE_SIZE[2] / 2.0))),
        Box(name="operator", shape="box", size=size, pose=Pose(xyz=centre)),
    ])


class SceneFileError(FormatError):
    """A scene file that is not a valid scene (the message names the file and the first problems)."""


def load_scene(path: Path) -> Scene:
    """A scene file; raises `SceneFileError` (the file and its problems in one line) when it is not valid, and
    `OSError` when it cannot be read."""
    data = Path(path).read_bytes()
    try:
        return SCENE_ADAPTER.validate_json(data)
    except ValidationError as err:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'file'}: {e['msg']}" for e in err.errors()[:5])
        raise SceneFileError(f"{path}: not a valid scene: {problems}") from None


def save_scene(scene: Scene, path: Path) -> None:
    """Write `scene` to `path` atomically (never half-written)."""
    write_bytes_atomic(Path(path), (scene.model_dump_json(indent=2) + "\n").encode(), overwrite=True)
