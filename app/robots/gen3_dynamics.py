"""The Kinova Gen3's dynamics: link inertials and joint servos, beside the kinematic table of `app.robots.gen3`.

Inertials are Kinova's own (the full inertia tensors of its URDF, `shared/assets/gen3/gen3_macro.xacro`, which
MuJoCo Menagerie's Gen3 diagonalises); the servos are Menagerie's position actuators (`shared/gen3.md`,
Dynamics). Damping and armature are our choices: Kinova publishes neither.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True)
class Inertial:
    """A link's mass (kg), centre of mass in the link frame (m) and inertia tensor about it (kg m^2)."""

    mass: float
    com: tuple[float, float, float]
    #: ixx, iyy, izz, ixy, ixz, iyz (the order of MJCF's `fullinertia`)
    inertia: tuple[float, float, float, float, float, float]


#: Per link, base to bracelet, in `gen3.LINKS` order (the tool frame has no mass).
INERTIALS: Final = (
    Inertial(1.697, (-0.000648, -0.000166, 0.084487), (0.004622, 0.004495, 0.002079, 9e-06, 6e-05, 9e-06)),
    Inertial(1.3773, (-2.3e-05, -0.010364, -0.07336), (0.00457, 0.004831, 0.001409, 1e-06, 2e-06, 0.000448)),
    Inertial(1.1636, (-4.4e-05, -0.09958, -0.013278), (0.011088, 0.001072, 0.011255, 5e-06, 0.0, -0.000691)),
    Inertial(1.1636, (-4.4e-05, -0.006641, -0.117892), (0.010932, 0.011127, 0.001043, 0.0, -7e-06, 0.000606)),
    Inertial(0.9302, (-1.8e-05, -0.075478, -0.015006), (0.008147, 0.000631, 0.008316, -1e-06, 0.0, -0.0005)),
    Inertial(0.6781, (1e-06, -0.009432, -0.063883), (0.001596, 0.001607, 0.000399, 0.0, 0.0, 0.000256)),
    Inertial(0.6781, (1e-06, -0.045483, -0.00965), (0.001641, 0.00041, 0.001641, 0.0, 0.0, -0.000278)),
    Inertial(0.5, (0.000281, 0.011402, -0.029798), (0.000587, 0.000369, 0.000609, 3e-06, 3e-06, -0.000118)),
)


@dataclass(frozen=True)
class Servo:
    """A joint's position servo: torque = clip(kp (q_target - q) - kv dq, -torque_limit, torque_limit)."""

    kp: float  # N m / rad
    kv: float  # N m s / rad
    torque_limit: float  # N m


LARGE_ACTUATOR: Final = Servo(kp=2000.0, kv=100.0, torque_limit=105.0)  # joints 1-4
SMALL_ACTUATOR: Final = Servo(kp=500.0, kv=50.0, torque_limit=52.0)  # joints 5-7
SERVOS: Final = (LARGE_ACTUATOR,) * 4 + (SMALL_ACTUATOR,) * 3

#: Viscous joint damping (N m s / rad) and reflected rotor inertia (kg m^2) per joint: our choices. The armature
#: also keeps the explicit step stable while a servo saturates (then its kv term is no longer implicit, and
#: kv * dt / inertia must stay below 2 on the light wrist joints).
JOINT_DAMPING: Final = 0.1
JOINT_ARMATURE: Final = 0.1

GRAVITY: Final = 9.81  # m/s^2
