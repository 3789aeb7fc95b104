"""The three target poses of the paper's experiment (its Experiment section), as data.

Each target is a surface patch the tool tip must touch at its centre, the tool as perpendicular to the surface as
it can be. The paper does not publish its poses; ours are three tool poses in front of the arm, each reached
exactly by a configuration inside the paper's training ranges (`reference_deg`), spread over the workspace:
high on the right, in the middle, low on the left. The surface normal points out of the surface towards the
approaching tool (the opposite of the tool's z axis at the reference configuration), and the target area is a
square of `half_size` either side of the centre, as the paper's gray boxes. The console draws them and
`embody experiment reach` scores contacts against them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from app.robots.description import get_robot
from app.robots.kinematics import Kinematics


@dataclass(frozen=True)
class Target:
    name: str
    reference_deg: tuple[float, ...]  # a Gen3 configuration (deg) inside the training ranges that reaches it
    half_size: float = 0.05  # m, half the side of the square target area
    depth: float = 0.02  # m, thickness of the drawn box behind the surface

    @property
    def pose(self):
        """The tool pose at the reference configuration (pin.SE3)."""
        return _pose(self.reference_deg)

    @property
    def centre(self) -> np.ndarray:
        return self.pose.translation.copy()

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the surface, pointing towards the approaching tool."""
        return -self.pose.rotation[:, 2].copy()

    @property
    def rotation(self) -> np.ndarray:
        """Surface frame: z along the normal, x and y spanning the target area."""
        return self.pose.rotation @ np.diag([1.0, -1.0, -1.0])


@cache
def _pose(reference_deg: tuple[float, ...]):
    return Kinematics(get_robot("gen3")).tool_pose(np.deg2rad(reference_deg))


TARGETS: tuple[Target, ...] = (
    Target("target 1", (60.0, 100.0, 20.0, -80.0, 30.0, -30.0, -40.0)),
    Target("target 2", (75.0, 85.0, 45.0, -100.0, 45.0, -45.0, -45.0)),
    Target("target 3", (5.0, 110.0, 30.0, -70.0, 10.0, -80.0, -10.0)),
)


def signed_distance(target: Target, point: np.ndarray) -> float:
    """Distance of a point in front of the surface (positive) or behind it (negative), m."""
    return float(np.dot(np.asarray(point) - target.centre, target.normal))


def in_area(target: Target, point: np.ndarray) -> bool:
    """Whether a point projects onto the target area."""
    d = np.asarray(point) - target.centre
    local = target.rotation.T @ d
    return bool(abs(local[0]) <= target.half_size and abs(local[1]) <= target.half_size)


def orientation_similarity(target: Target, tool_rotation: np.ndarray) -> float:
    """Cosine similarity of the tool's approach axis (its z) with the inward surface normal: 1 = perpendicular."""
    return float(np.dot(np.asarray(tool_rotation)[:, 2], -target.normal))
