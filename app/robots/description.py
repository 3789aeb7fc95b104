"""Robot description records: another arm is configuration, not code.

A `RobotDescription` names a URDF, the actuated joints the teleoperation drives, their position, velocity and
acceleration limits, the home configuration, the training ranges for the generated dataset and the collision
model with its checked pairs. Everything that moves a robot (kinematics, safety filter, drivers, datasets, the
scene) reads these records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

from app.core.errors import UnknownRobotError
from app.core.paths import shipped_urdf_dir
from app.robots import gen3
from app.robots.collision import CollisionModel, gen3_collision_model, urdf_collision_model


@dataclass(frozen=True)
class RobotDescription:
    """Everything the project needs to know about one arm."""

    name: str
    urdf_path: Path
    joint_names: tuple[str, ...]  # the actuated joints, in command order
    lower: tuple[float, ...]  # rad, position limits the safety filter enforces (software bounds included)
    upper: tuple[float, ...]  # rad
    velocity_limits: tuple[float, ...]  # rad/s, the per-step clamp of the safety filter
    acceleration_limits: tuple[float, ...]  # rad/s^2
    home: tuple[float, ...]  # rad
    training_ranges: tuple[tuple[float, float], ...]  # rad, where the robot dataset samples configurations
    start: tuple[float, ...]  # rad, the experiment's start configuration (operator's arm stretched forward)
    tool_frame: str
    base_frame: str
    #: Capsules, their hulls and the checked self pairs (app.robots.collision): what the collision guard checks.
    collision: CollisionModel = field(compare=False, repr=False)
    #: Folder that `package://` mesh URIs resolve against (None: primitives only).
    package_root: Path | None = None
    #: Joints in the URDF that are not driven (fingers) and are locked at this value (rad or m).
    locked_joints: dict[str, float] = field(default_factory=dict)
    continuous: tuple[bool, ...] = ()  # True where the hardware joint turns without limit
    #: The same arm drawn with primitive shapes (None: only `urdf_path`); `--robot-visual primitive` uses it.
    primitive_urdf_path: Path | None = None

    def visual_urdf(self, visual: str = "mesh") -> Path:
        """The URDF to draw: "mesh" is `urdf_path`; "primitive" is `primitive_urdf_path` where there is one."""
        if visual == "primitive" and self.primitive_urdf_path is not None:
            return self.primitive_urdf_path
        return self.urdf_path

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.lower), np.array(self.upper)

    def training_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = np.array(self.training_ranges)
        return r[:, 0], r[:, 1]


def _gen3() -> RobotDescription:
    lower, upper, continuous = [], [], []
    for j in gen3.JOINTS:
        lo, hi = j.limit if j.limit else (-gen3.CONTINUOUS_SOFT_LIMIT, gen3.CONTINUOUS_SOFT_LIMIT)
        lower.append(lo)
        upper.append(hi)
        continuous.append(j.limit is None)
    return RobotDescription(
        name="gen3",
        urdf_path=shipped_urdf_dir() / "gen3.urdf",
        joint_names=tuple(j.name for j in gen3.JOINTS),
        lower=tuple(lower),
        upper=tuple(upper),
        velocity_limits=(gen3.VELOCITY_LIMIT,) * 7,
        acceleration_limits=(gen3.ACCELERATION_LIMIT,) * 7,
        home=tuple(math.radians(v) for v in gen3.HOME_DEG),
        training_ranges=tuple((math.radians(lo), math.radians(hi)) for lo, hi in gen3.TRAINING_RANGES_DEG),
        start=tuple(math.radians(v) for v in gen3.START_DEG),
        tool_frame=gen3.TOOL_FRAME,
        base_frame="base_link",
        collision=gen3_collision_model(),
        continuous=tuple(continuous),
        primitive_urdf_path=shipped_urdf_dir() / "gen3_primitive.urdf",
    )


def example_robot_data_root() -> Path | None:
    """example-robot-data's `robots/` folder inside the installed wheel (data only, no Python loader)."""
    import sysconfig

    for key in ("purelib", "platlib"):
        candidate = Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    return None


def _from_urdf(name: str, relative: str, joints: tuple[str, ...], tool: str, base: str,
               home: tuple[float, ...], locked: dict[str, float] | None = None,
               velocity_scale: float = 1.0, acceleration: float = 5.0) -> RobotDescription:
    """A description whose limits come from an example-robot-data URDF; training ranges: the middle half."""
    root = example_robot_data_root()
    if root is None:
        raise UnknownRobotError(f"robot {name!r} needs the example-robot-data package, which is not installed")
    import pinocchio as pin

    urdf = root / relative
    model = pin.buildModelFromUrdf(str(urdf))
    lower, upper, vel = [], [], []
    for jn in joints:
        jid = model.getJointId(jn)
        idx = model.joints[jid].idx_q
        lower.append(float(model.lowerPositionLimit[idx]))
        upper.append(float(model.upperPositionLimit[idx]))
        vel.append(float(model.velocityLimit[model.joints[jid].idx_v]) * velocity_scale)
    ranges = tuple((lo + 0.25 * (hi - lo), hi - 0.25 * (hi - lo)) for lo, hi in zip(lower, upper, strict=True))
    return RobotDescription(
        name=name, urdf_path=urdf, joint_names=joints, lower=tuple(lower), upper=tuple(upper),
        velocity_limits=tuple(vel), acceleration_limits=(acceleration,) * len(joints), home=home,
        training_ranges=ranges, start=home, tool_frame=tool, base_frame=base, package_root=root.parent,
        locked_joints=locked or {}, continuous=(False,) * len(joints),
        collision=urdf_collision_model(name, urdf, root.parent, joints, locked or {}),
    )


def _panda() -> RobotDescription:
    return _from_urdf(
        "panda", "panda_description/urdf/panda.urdf", tuple(f"panda_joint{i}" for i in range(1, 8)),
        tool="panda_hand_tcp", base="panda_link0", home=(0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        locked={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02},
    )


def _xarm7() -> RobotDescription:
    return _from_urdf(
        "xarm7", "xarm_description/urdf/xarm7.urdf", tuple(f"joint{i}" for i in range(1, 8)),
        tool="link_eef", base="link_base", home=(0.0, 0.0, 0.0, 0.5, 0.0, 0.5, 0.0),
    )


_REGISTRY = {"gen3": _gen3, "panda": _panda, "xarm7": _xarm7}
DEFAULT_ROBOT = "gen3"


def robot_names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


@cache
def get_robot(name: str = DEFAULT_ROBOT) -> RobotDescription:
    """The description registered under `name`; an unknown name lists the registered ones."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise UnknownRobotError(f"unknown robot {name!r}; registered robots: {', '.join(_REGISTRY)}") from None
    return factory()
