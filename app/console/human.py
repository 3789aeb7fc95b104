"""The operator in the scene: example-robot-data's human model, its right arm driven by the 12 incoming angles.

The model (`human_description/robots/human.urdf`, ISB axes) is Y-up with X forward and Z to the person's right;
its zero pose stands with the arms hanging, palms forward: the same neutral as the Xsens joint angles (the N-pose
with the arm down). A parent frame turns it to the scene's Z-up (+90 deg about X: its Y becomes Z, its right
becomes -Y), so it faces +X like the robot and its right arm is on the same side as the robot's reach.

Mapping (Xsens ZXY Euler angles, degrees -> the model's right-arm joints, radians; signs from the joint axes):

=====================  ==========================================  =======================================
model joint (axis)     driven by                                   why
=====================  ==========================================  =======================================
right_clavicle_X (-x)  + jRightT4Shoulder_x                        girdle elevation lifts the whole arm
right_shoulder_Z (+z)  + jRightShoulder_z + jRightT4Shoulder_z     flexion; the model has no girdle flexion
right_shoulder_X (-x)  + jRightShoulder_x                          abduction (the -x axis makes + lateral)
right_shoulder_Y (+y)  + jRightShoulder_y                          + internal rotation swings the forearm in
right_elbow_Z (+z)     + jRightElbow_z                             flexion
right_elbow_Y (+y)     + jRightElbow_y + jRightWrist_y             pronation: thumb from lateral to forward
right_wrist_Z (+z)     + jRightWrist_z                             flexion
right_wrist_X (-x)     - jRightWrist_x                             ulnar deviation turns toward the little
                                                                   finger (medial), against the -x axis
=====================  ==========================================  =======================================

Not shown: jRightT4Shoulder_y (girdle protraction) and jRightElbow_x (carrying angle); the model has no such
joints. The figure is a picture of what the sensors report, not a biomechanical fit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import numpy as np

from app.console.human_meshes import reduced_mesh
from app.console.urdf_view import UrdfView, load_urdf
from app.operator.angles import index
from app.robots import workcell
from app.robots.description import example_robot_data_root

#: The model joints the console drives, in the order `arm_joint_values` returns them.
ARM_JOINTS: Final = ("right_clavicle_joint_X", "right_shoulder_Z", "right_shoulder_X", "right_shoulder_Y",
                     "right_elbow_Z", "right_elbow_Y", "right_wrist_Z", "right_wrist_X")

#: (model joint, [(sign, Xsens angle name), ...]) - the table above, as data.
MAPPING: Final[tuple[tuple[str, tuple[tuple[float, str], ...]], ...]] = (
    ("right_clavicle_joint_X", ((1.0, "jRightT4Shoulder_x"),)),
    ("right_shoulder_Z", ((1.0, "jRightShoulder_z"), (1.0, "jRightT4Shoulder_z"))),
    ("right_shoulder_X", ((1.0, "jRightShoulder_x"),)),
    ("right_shoulder_Y", ((1.0, "jRightShoulder_y"),)),
    ("right_elbow_Z", ((1.0, "jRightElbow_z"),)),
    ("right_elbow_Y", ((1.0, "jRightElbow_y"), (1.0, "jRightWrist_y"))),
    ("right_wrist_Z", ((1.0, "jRightWrist_z"),)),
    ("right_wrist_X", ((-1.0, "jRightWrist_x"),)),
)

_MATRIX = np.zeros((len(ARM_JOINTS), 12))
for _row, (_joint, _terms) in enumerate(MAPPING):
    for _sign, _name in _terms:
        _MATRIX[_row, index(_name)] = _sign

#: Height of the figure's root (its pelvis) above its feet' frames in example-robot-data's human.urdf (m).
PELVIS_HEIGHT: Final = 0.98
#: Where the figure stands in the scene's world (its floor at z = 0): on the workcell's operator spot, facing +X
#: like the robot (the scene puts the robot's base `-workcell.FLOOR_Z` above the floor).
POSITION: Final = (*workcell.OPERATOR_SPOT, PELVIS_HEIGHT)
#: Y-up to Z-up: +90 deg about X (w, x, y, z).
WXYZ: Final = (float(np.cos(np.pi / 4)), float(np.sin(np.pi / 4)), 0.0, 0.0)


def arm_joint_values(angles_deg: np.ndarray) -> np.ndarray:
    """(12,) Xsens angles (deg) -> (8,) model joint values (rad) in `ARM_JOINTS` order."""
    return np.deg2rad(_MATRIX @ np.asarray(angles_deg, dtype=float))


def human_urdf_path() -> Path | None:
    root = example_robot_data_root()
    path = None if root is None else root / "human_description" / "robots" / "human.urdf"
    return path if path is not None and path.is_file() else None


class HumanView:
    """The human figure under `/human`; `set(angles)` shows the operator's right arm."""

    def __init__(self, server: Any, root: str = "/human") -> None:
        path = human_urdf_path()
        if path is None:
            raise FileNotFoundError("example-robot-data's human.urdf is not installed (pip package "
                                    "example-robot-data): the console shows the robot only")
        package = path.parents[3]  # .../share/example-robot-data: what `package://example-robot-data/` names
        self.frame = server.scene.add_frame(root, wxyz=WXYZ, position=POSITION, show_axes=False)
        urdf = load_urdf(path, {"example-robot-data": package}, substitute=reduced_mesh)  # the shipped copies
        self.view = UrdfView(server, urdf, root, ARM_JOINTS)
        self.label = server.scene.add_label(f"{root}/label", "operator (incoming angles)",
                                            position=(0.0, 1.0, 0.0))

    def set(self, angles_deg: np.ndarray | None) -> bool:
        if angles_deg is None:
            return False
        return self.view.set(arm_joint_values(angles_deg))
