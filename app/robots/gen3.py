"""The Kinova Gen3 7-DOF arm: the one source of truth for its kinematics, limits and drawing geometry.

Figures from `shared/gen3.md` (Kinova's published description, GEN3_URDF_V12). `models/gen3.urdf` is generated
from this table by `embody robot urdf` (or `python -m app.robots.urdf_builder`); a test keeps the two in sync.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

PI: Final = math.pi


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint about its local z axis: the child frame in the parent frame (URDF origin)."""

    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]  # m
    rpy: tuple[float, float, float]  # rad, fixed-axis XYZ as URDF `rpy`
    limit: tuple[float, float] | None  # rad; None: continuous on the hardware
    link_radius: float  # m, radius of the cylinder drawn for the child link


LINKS: Final = (
    "base_link", "shoulder_link", "half_arm_1_link", "half_arm_2_link", "forearm_link",
    "spherical_wrist_1_link", "spherical_wrist_2_link", "bracelet_link", "end_effector_link",
)

#: Link masses (kg), base to bracelet.
LINK_MASSES: Final = (1.697, 1.3773, 1.1636, 1.1636, 0.9302, 0.6781, 0.6781, 0.5006)

JOINTS: Final = (
    JointSpec("joint_1", "base_link", "shoulder_link", (0.0, 0.0, 0.15643), (PI, 0.0, 0.0), None, 0.045),
    JointSpec("joint_2", "shoulder_link", "half_arm_1_link", (0.0, 0.005375, -0.12838), (PI / 2, 0.0, 0.0),
              (-2.41, 2.41), 0.045),
    JointSpec("joint_3", "half_arm_1_link", "half_arm_2_link", (0.0, -0.21038, -0.006375), (-PI / 2, 0.0, 0.0),
              None, 0.045),
    JointSpec("joint_4", "half_arm_2_link", "forearm_link", (0.0, 0.006375, -0.21038), (PI / 2, 0.0, 0.0),
              (-2.66, 2.66), 0.045),
    JointSpec("joint_5", "forearm_link", "spherical_wrist_1_link", (0.0, -0.20843, -0.006375), (-PI / 2, 0.0, 0.0),
              None, 0.035),
    JointSpec("joint_6", "spherical_wrist_1_link", "spherical_wrist_2_link", (0.0, 0.00017505, -0.10593),
              (PI / 2, 0.0, 0.0), (-2.23, 2.23), 0.035),
    JointSpec("joint_7", "spherical_wrist_2_link", "bracelet_link", (0.0, -0.10593, -0.00017505), (-PI / 2, 0.0, 0.0),
              None, 0.035),
)

#: The fixed tool frame on the bracelet.
TOOL_XYZ: Final = (0.0, 0.0, -0.061525)
TOOL_RPY: Final = (PI, 0.0, 0.0)
TOOL_FRAME: Final = "end_effector_link"

#: Software bound for the joints that are continuous on the hardware (rad). Two full turns of travel keep the
#: unwrapped command continuous through +-180 deg while still bounding a runaway.
CONTINUOUS_SOFT_LIMIT: Final = 2 * PI

#: Kinova's description: 0.8727 rad/s (50 deg/s) for every joint.
VELOCITY_LIMIT: Final = 0.8727
#: Our choice (no Kinova figure in the description): 5 rad/s^2 reaches full speed in 0.17 s.
ACCELERATION_LIMIT: Final = 5.0

#: Kinova "Home" (deg): (0, 15, 180, -130, 0, 55, 90).
HOME_DEG: Final = (0.0, 15.0, 180.0, -130.0, 0.0, 55.0, 90.0)

#: The paper's Table I training ranges (deg), "part one data of the manipulator".
TRAINING_RANGES_DEG: Final = (
    (-15.0, 90.0), (60.0, 120.0), (-15.0, 90.0), (-120.0, -60.0), (-90.0, 180.0), (-90.0, 30.0), (-90.0, 0.0),
)

#: The paper's fixed start configuration for the experiment: the operator's arm stretched forward, the arm in
#: the middle of its training ranges with the elbow straightened as far as those ranges allow.
START_DEG: Final = (0.0, 90.0, 0.0, -60.0, 0.0, -30.0, 0.0)

#: Drawing radii (our approximation, not Kinova figures).
BASE_RADIUS: Final = 0.05
BASE_HEIGHT: Final = 0.156

#: Collision capsules fitted to Kinova's meshes (`shared/assets/gen3/meshes`, the bracelet without the vision
#: module): (link, segment start, segment end (m, in the link's frame), radius (m)). Every mesh vertex lies
#: inside its link's capsules. Regenerate with `python -m app.robots.collision <mesh folder>`; each capsule's
#: hull (the scene's tighter shape) is in `assets/gen3/collision_hulls.json` (`... <mesh folder> --hulls FILE`).
COLLISION_CAPSULES: Final = (
    ('base_link', (0.0, 0.0, 0.0), (0.0, 0.0, 0.14148), 0.0544),
    ('shoulder_link', (0.0, 0.0, -0.0933), (0.0, 0.0, -0.03646), 0.0557),
    ('shoulder_link', (0.0, -0.0091, -0.12838), (0.0, -0.03243, -0.12838), 0.0541),
    ('half_arm_1_link', (0.0, -0.19509, -0.00637), (0.0, 0.00591, -0.00637), 0.0545),
    ('half_arm_2_link', (0.0, 0.0, -0.16951), (0.0, 0.0, -0.03033), 0.0522),
    ('half_arm_2_link', (0.0, -0.0038, -0.21038), (0.0, -0.03868, -0.21038), 0.0519),
    ('forearm_link', (0.0, -0.17697, -0.00637), (0.0, 0.00384, -0.00637), 0.0559),
    ('spherical_wrist_1_link', (0.0, 0.0, -0.07284), (0.0, 0.0, -0.03496), 0.0465),
    ('spherical_wrist_1_link', (0.0, -0.01629, -0.10593), (0.0, -0.03461, -0.10593), 0.0451),
    ('spherical_wrist_2_link', (0.0, 0.0, -0.04426), (0.0, 0.0, -0.04426), 0.0289),
    ('spherical_wrist_2_link', (0.0, -0.07945, -0.00018), (0.0, 0.00094, -0.00018), 0.052),
    ('bracelet_link', (0.0, 0.0, -0.05514), (0.0, 0.0, -0.0222), 0.0387),
)



#: The link pairs checked for self-collision: the 7 of the 28 that Kinova's MoveIt configuration
#: (`shared/assets/gen3/gen3.srdf`) leaves enabled for the bare arm (the others are adjacent or never meet
#: inside the joint limits).
COLLISION_PAIRS: Final = (
    ("base_link", "spherical_wrist_2_link"), ("base_link", "bracelet_link"),
    ("shoulder_link", "spherical_wrist_2_link"), ("shoulder_link", "bracelet_link"),
    ("half_arm_1_link", "spherical_wrist_2_link"), ("half_arm_1_link", "bracelet_link"),
    ("base_link", "spherical_wrist_1_link"),
)
