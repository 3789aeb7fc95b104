"""The operator model: the arm angles a person mimicking the Gen3 would show, and back.

This is the paper's kinematic correspondence (its Kinematic mapping section) written as a function, so that the
paired dataset, the demo source and the simulated reach participant can be produced without an Xsens suit.
It is a documented stand-in that real recordings replace; see docs/operator_model.md for the full table.

Correspondence (robot joints in degrees, each continuous joint wrapped about the middle of its training range):

====================  =================================  ===========================================
robot                 human (Xsens jointAngle, degrees)  formula (nominal gains g)
====================  =================================  ===========================================
J1                    shoulder abduction (x)             A = g1 * J1                (horizontal swing)
J2                    shoulder flexion (z)               F = 90 + g2 * (90 - J2)    (J2 = 90: arm forward)
J3                    upper-arm rotation (y)             R = g3 * J3                (+: internal)
J4                    elbow flexion (z)                  E = g4 * (-60 - J4)        (J4 = -60: straight)
J5 + J7               forearm pronation (y)              P = g5 * (J5 + J7)         (+: pronation)
J6, alpha = -J7       wrist ulnar deviation (x)          D = g7 * (-J6) cos(alpha)
J6, alpha = -J7       wrist flexion (z)                  W = g6 * (-J6) sin(alpha)
====================  =================================  ===========================================

J5-J7 are the wrist: J7 is mapped to no human joint. With alpha = 0 the J6 axis is the deviation axis of a
thumb-up hand and J5 alone is the forearm's rotation; to show wrist flexion the robot turns J5 by alpha (so J6's
axis lies along the flexion axis) and J7 by -alpha to cancel the roll, so the human's pronation is J5 + J7 and
(-J6, alpha) are polar coordinates of the (deviation, flexion) wrist pose. The straight wrist is J6 = 0, where
J5 and J7 are coaxial: there alpha can neither be seen on the person nor matters for the robot's tool pose (the
paper's design), and the inverse takes it from a reference configuration. At the experiment's start
configuration (gen3.START_DEG) the person holds the arm stretched forward, shoulder flexed 90 deg, elbow
straight, forearm neutral, the hand in its relaxed slight ulnar deviation (the robot's J6 = -30 deg: 10.5 deg).

Part of the total shoulder motion shows up at the shoulder girdle (the jRightT4Shoulder angles) rather than at
the glenohumeral joint (jRightShoulder), in proportions that differ between people; part of J1 may be done
with the trunk, which none of the 12 angles sees (the paper's participant 3). The inverse adds the girdle and
shoulder angles back together, so it does not depend on how a person splits the motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np

from app.operator.angles import index
from app.robots import gen3

#: Robot joint degrees at which every human angle is neutral (the arm stretched forward): gen3.START_DEG.
NEUTRAL_ROBOT_DEG: Final = np.array(gen3.START_DEG, dtype=float)

#: Each continuous robot joint is wrapped into (c - 180, c + 180] about the middle c of its training range,
#: so that a J5 of 181 deg (inside the range's far end) is not read as -179 deg.
_RANGE_MID_DEG: Final = np.array([(lo + hi) / 2.0 for lo, hi in gen3.TRAINING_RANGES_DEG])

# Positions of the angles the correspondence writes (app.operator.angles order).
T4_X, T4_Y, T4_Z = index("jRightT4Shoulder_x"), index("jRightT4Shoulder_y"), index("jRightT4Shoulder_z")
SH_X, SH_Y, SH_Z = index("jRightShoulder_x"), index("jRightShoulder_y"), index("jRightShoulder_z")
EL_X, EL_Y, EL_Z = index("jRightElbow_x"), index("jRightElbow_y"), index("jRightElbow_z")
WR_X, WR_Y, WR_Z = index("jRightWrist_x"), index("jRightWrist_y"), index("jRightWrist_z")

#: Nominal gains, per human motion: abduction, flexion, rotation, elbow, pronation, wrist flexion, deviation.
#: Chosen so the paper's training ranges land in comfortable human ranges: abduction -15..90, flexion 60..120,
#: internal rotation -12..72, elbow 0..60, pronation -90..90 (J5 + J7 spans 360 deg, no forearm does),
#: wrist flexion -24..72 and ulnar deviation -10.5..31.5 (a wrist deviates less than it flexes).
NOMINAL_GAINS: Final = (1.0, 1.0, 0.8, 1.0, 0.5, 0.8, 0.35)

#: Below this wrist excursion (deg of |J6|) alpha is blended towards the reference's alpha in the inverse.
ALPHA_BLEND_DEG: Final = 5.0


@dataclass(frozen=True)
class Correspondence:
    """How one person's arm angles follow the robot: gains, how the motion splits, constant offsets.

    gains: per human motion in `NOMINAL_GAINS` order (human degrees per robot degree).
    girdle_abduction, girdle_flexion: the fraction of the total shoulder abduction / flexion that the shoulder
        girdle takes (measured as jRightT4Shoulder x / z; the scapulohumeral rhythm is about 1/3 at large
        elevations, less in a person who keeps the shoulder down).
    girdle_rotation: jRightT4Shoulder y (protraction) per degree of girdle abduction.
    trunk_abduction: the fraction of J1's swing done by bending/turning the trunk: invisible in the 12 angles.
    wrist_pronation: the fraction of the forearm's pronation that the sensors put at the wrist (jRightWrist y).
    carrying_deg, carrying_per_flexion: the elbow's x angle (carrying angle) and its change with flexion.
    offsets_deg: added to all 12 angles (sensor-to-segment calibration offsets; a person's own neutral).
    """

    gains: tuple[float, ...] = NOMINAL_GAINS
    girdle_abduction: float = 0.15
    girdle_flexion: float = 0.12
    girdle_rotation: float = 0.5
    trunk_abduction: float = 0.0
    wrist_pronation: float = 0.1
    carrying_deg: float = 8.0
    carrying_per_flexion: float = 0.05
    offsets_deg: tuple[float, ...] = field(default_factory=lambda: (0.0,) * 12)

    def __post_init__(self) -> None:
        if len(self.gains) != 7 or any(abs(g) < 1e-3 for g in self.gains):
            raise ValueError(f"gains must be 7 non-zero values, got {self.gains}")
        if len(self.offsets_deg) != 12:
            raise ValueError(f"offsets_deg must hold 12 values, got {len(self.offsets_deg)}")
        for name in ("girdle_abduction", "girdle_flexion", "trunk_abduction", "wrist_pronation"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {getattr(self, name)}")


NOMINAL: Final = Correspondence()


def wrap_robot_deg(joints_deg: np.ndarray) -> np.ndarray:
    """Wrap (..., 7) robot degrees into (c - 180, c + 180] about each joint's training-range middle c."""
    j = np.asarray(joints_deg, dtype=float)
    return _RANGE_MID_DEG - ((_RANGE_MID_DEG - j + 180.0) % 360.0 - 180.0)


def robot_to_human(q_rad: np.ndarray, corr: Correspondence = NOMINAL) -> np.ndarray:
    """(..., 7) robot joint angles (rad) -> (..., 12) arm angles (deg) of a person mimicking them exactly.

    No noise, lag or range limit here: those belong to the person (app.operator.profiles).
    """
    q = np.asarray(q_rad, dtype=float)
    if q.shape[-1] != 7:
        raise ValueError(f"expected (..., 7) robot joint angles, got shape {q.shape}")
    j = wrap_robot_deg(np.rad2deg(q))
    g = corr.gains
    abduction = g[0] * j[..., 0] * (1.0 - corr.trunk_abduction)  # what the 12 angles can see of J1
    flexion = 90.0 + g[1] * (90.0 - j[..., 1])
    rotation = g[2] * j[..., 2]
    elbow = g[3] * (-60.0 - j[..., 3])
    pronation = g[4] * (j[..., 4] + j[..., 6])
    alpha = np.deg2rad(-j[..., 6])
    radius = -j[..., 5]  # wrist excursion from straight (robot degrees, + where the robot bends most)
    flex_w = g[5] * radius * np.sin(alpha)
    dev_w = g[6] * radius * np.cos(alpha)

    out = np.empty(q.shape[:-1] + (12,))
    girdle_abd = corr.girdle_abduction * abduction
    out[..., T4_X] = girdle_abd
    out[..., T4_Y] = corr.girdle_rotation * girdle_abd
    out[..., T4_Z] = corr.girdle_flexion * flexion
    out[..., SH_X] = abduction - girdle_abd
    out[..., SH_Y] = rotation
    out[..., SH_Z] = flexion - corr.girdle_flexion * flexion
    out[..., EL_X] = corr.carrying_deg + corr.carrying_per_flexion * elbow
    out[..., EL_Y] = (1.0 - corr.wrist_pronation) * pronation
    out[..., EL_Z] = elbow
    out[..., WR_X] = dev_w
    out[..., WR_Y] = corr.wrist_pronation * pronation
    out[..., WR_Z] = flex_w
    return out + np.asarray(corr.offsets_deg)


def human_to_robot(angles_deg: np.ndarray, corr: Correspondence = NOMINAL,
                   reference_q: np.ndarray | None = None) -> np.ndarray:
    """(..., 12) arm angles (deg) -> (..., 7) robot joint angles (rad): the approximate inverse.

    Exact for `robot_to_human` outputs whose wrist is more than `ALPHA_BLEND_DEG` from neutral. Near a neutral
    wrist alpha is invisible, so it is blended towards the alpha of `reference_q` (default alpha = 0, J7 = 0):
    J5 + J7 still carries the forearm's rotation exactly. Wrist poses outside the correspondence's image (e.g.
    flexion with radial deviation) give an alpha outside [0, 90] deg (within (-45, 135]), i.e. J7 outside its
    training range.
    """
    a = np.asarray(angles_deg, dtype=float)
    if a.shape[-1] != 12:
        raise ValueError(f"expected (..., 12) arm angles, got shape {a.shape}")
    a = a - np.asarray(corr.offsets_deg)
    g = corr.gains
    abduction = (a[..., T4_X] + a[..., SH_X]) / (1.0 - corr.trunk_abduction)
    flexion = a[..., T4_Z] + a[..., SH_Z]
    pronation = a[..., EL_Y] + a[..., WR_Y]
    u = a[..., WR_X] / g[6]  # radius * cos(alpha)
    v = a[..., WR_Z] / g[5]  # radius * sin(alpha)
    radius = np.hypot(u, v)
    alpha = np.arctan2(v, u)
    # (r, alpha) and (-r, alpha + 180) are the same pose: fold alpha into (-45, 135] deg, centred on the
    # training range's [0, 90] so that noise around alpha = 0 or 90 never flips the sign of the bend.
    flip = (alpha > 0.75 * np.pi) | (alpha <= -0.25 * np.pi)
    alpha = np.where(alpha <= -0.25 * np.pi, alpha + np.pi, np.where(alpha > 0.75 * np.pi, alpha - np.pi, alpha))
    radius = np.where(flip, -radius, radius)
    if reference_q is None:
        alpha_ref = np.zeros_like(alpha)
    else:
        alpha_ref = np.deg2rad(-wrap_robot_deg(np.rad2deg(np.asarray(reference_q, dtype=float)))[..., 6])
    w = np.clip(np.abs(radius) / ALPHA_BLEND_DEG, 0.0, 1.0)
    w = w * w * (3.0 - 2.0 * w)  # smoothstep: alpha changes continuously through the neutral wrist
    alpha = w * alpha + (1.0 - w) * alpha_ref

    j = np.empty(a.shape[:-1] + (7,))
    j[..., 0] = abduction / g[0]
    j[..., 1] = 90.0 - (flexion - 90.0) / g[1]
    j[..., 2] = a[..., SH_Y] / g[2]
    j[..., 3] = -60.0 - a[..., EL_Z] / g[3]
    j[..., 6] = -np.rad2deg(alpha)
    j[..., 4] = pronation / g[4] - j[..., 6]
    j[..., 5] = -radius
    return np.deg2rad(j)
