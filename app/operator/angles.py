"""The human arm frame: the one definition of the 12 operator angles used by every part of embody.

Twelve angles in **degrees**, in the Xsens MVN `jointAngle` convention (Euler ZXY, ISB recommendations), for the
four right-arm joints in this order, each as (x, y, z):

=====================  =============================  ==============================  ====================
joint                  x                              y                               z
=====================  =============================  ==============================  ====================
jRightT4Shoulder       abduction / adduction          internal / external rotation    flexion / extension
jRightShoulder         abduction / adduction          internal / external rotation    flexion / extension
jRightElbow            ulnar / radial deviation       pronation / supination          flexion / extension
jRightWrist            ulnar / radial deviation       pronation / supination          flexion / extension
=====================  =============================  ==============================  ====================

These are exactly the values 18..29 of an MVNX frame's `jointAngle` (three per joint, in `<joints>` order).
The models, the service, every motion source and the console import these names; none re-types them.

`PLAUSIBLE_RANGES_DEG` bounds what a human arm can show (generous anatomical limits plus a margin for sensor
offsets, checked against a real MVN export): the service refuses a frame outside them. They are a sanity check
on the input, not the operator's comfortable range.
"""

from __future__ import annotations

from typing import Final

import numpy as np

JOINTS: Final = ("jRightT4Shoulder", "jRightShoulder", "jRightElbow", "jRightWrist")
AXES: Final = ("x", "y", "z")

#: The 12 angle names, in order: `jRightShoulder_z` is the shoulder's flexion/extension.
ANGLE_NAMES: Final[tuple[str, ...]] = tuple(f"{joint}_{axis}" for joint in JOINTS for axis in AXES)
N_ANGLES: Final = len(ANGLE_NAMES)  # 12

#: The slice of an MVNX frame's `jointAngle` vector that holds these angles (when `<joints>` has the
#: standard MVN order; readers locate the joints by name rather than trusting it).
MVNX_SLICE: Final = slice(18, 30)

MOTION_NAMES: Final[dict[str, str]] = {
    "jRightT4Shoulder_x": "shoulder girdle abduction/adduction",
    "jRightT4Shoulder_y": "shoulder girdle internal/external rotation",
    "jRightT4Shoulder_z": "shoulder girdle flexion/extension",
    "jRightShoulder_x": "shoulder abduction/adduction",
    "jRightShoulder_y": "upper arm internal/external rotation",
    "jRightShoulder_z": "shoulder flexion/extension",
    "jRightElbow_x": "elbow ulnar/radial deviation (carrying angle)",
    "jRightElbow_y": "forearm pronation/supination",
    "jRightElbow_z": "elbow flexion/extension",
    "jRightWrist_x": "wrist ulnar/radial deviation",
    "jRightWrist_y": "wrist pronation/supination",
    "jRightWrist_z": "wrist flexion/extension",
}

#: (low, high) in degrees per angle, in `ANGLE_NAMES` order; outside them a frame is refused.
PLAUSIBLE_RANGES_DEG: Final[tuple[tuple[float, float], ...]] = (
    (-60.0, 60.0), (-60.0, 60.0), (-60.0, 60.0),  # T4-shoulder: the girdle moves little
    (-90.0, 180.0), (-120.0, 120.0), (-90.0, 180.0),  # shoulder
    (-60.0, 60.0), (-120.0, 150.0), (-30.0, 170.0),  # elbow
    (-60.0, 60.0), (-90.0, 90.0), (-100.0, 100.0),  # wrist
)
PLAUSIBLE_LOW_DEG: Final = np.array([r[0] for r in PLAUSIBLE_RANGES_DEG])
PLAUSIBLE_HIGH_DEG: Final = np.array([r[1] for r in PLAUSIBLE_RANGES_DEG])


def index(name: str) -> int:
    """Position of an angle by name; an unknown name lists the valid ones."""
    try:
        return ANGLE_NAMES.index(name)
    except ValueError:
        raise KeyError(f"unknown angle {name!r}; valid names: {', '.join(ANGLE_NAMES)}") from None


def out_of_range(angles_deg: np.ndarray) -> list[str]:
    """Names (with value and range) of the angles outside the plausible human range; empty when all are fine."""
    a = np.asarray(angles_deg, dtype=float).reshape(-1)
    bad = np.flatnonzero((a < PLAUSIBLE_LOW_DEG) | (a > PLAUSIBLE_HIGH_DEG))
    return [
        f"{ANGLE_NAMES[i]}={a[i]:.1f} deg outside [{PLAUSIBLE_LOW_DEG[i]:.0f}, {PLAUSIBLE_HIGH_DEG[i]:.0f}]"
        for i in bad
    ]
