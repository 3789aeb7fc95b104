"""Scene markers: the tool's recent trail, the experiment's targets with their areas, the floor grid."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from app.console.targets import TARGETS

TRAIL_COLOR_NEW = np.array([255, 140, 0])  # orange: where the tool is now
TRAIL_COLOR_OLD = np.array([60, 90, 160])  # blue-grey: where it was


def add_targets(server: Any, root: str = "/targets") -> list[Any]:
    """Each target: a translucent grey box behind its area, its centre dot, the normal and a label."""
    import viser.transforms as tf

    handles = []
    for i, target in enumerate(TARGETS):
        base = f"{root}/{i + 1}"
        rotation = target.rotation
        wxyz = tf.SO3.from_matrix(rotation).wxyz
        box_centre = target.centre - 0.5 * target.depth * target.normal  # the box lies behind the surface
        handles.append(server.scene.add_box(f"{base}/area", dimensions=(2 * target.half_size, 2 * target.half_size,
                                                                          target.depth),
                                            color=(150, 150, 150), opacity=0.45, wxyz=wxyz, position=box_centre))
        handles.append(server.scene.add_icosphere(f"{base}/centre", radius=0.008, color=(90, 90, 90),
                                                  position=target.centre))
        tip = target.centre + 0.08 * target.normal
        handles.append(server.scene.add_line_segments(f"{base}/normal", np.array([[target.centre, tip]]),
                                                      colors=(90, 90, 90), line_width=2.0))
        handles.append(server.scene.add_label(f"{base}/label", target.name, position=tip))
    return handles


class Trail:
    """The tool's recent positions as a point cloud fading from old (blue-grey) to new (orange)."""

    def __init__(self, server: Any, name: str = "/trail", max_points: int = 300, point_size: float = 0.008) -> None:
        self.max_points = max_points
        self._cloud = server.scene.add_point_cloud(name, points=np.zeros((1, 3), np.float32),
                                                   colors=np.array([TRAIL_COLOR_NEW], np.uint8),
                                                   point_size=point_size, point_shape="circle")
        self._count = -1
        self._last: np.ndarray | None = None

    def set(self, points: Sequence[np.ndarray]) -> bool:
        """Show the last `max_points` tool positions; writes nothing when the trail has not changed."""
        pts = list(points)[-self.max_points:]
        if not pts:
            return False
        last = np.asarray(pts[-1])
        if self._last is not None and len(pts) == self._count and np.allclose(last, self._last):
            return False
        self._count, self._last = len(pts), last.copy()
        arr = np.asarray(pts, dtype=np.float32)
        w = np.linspace(0.0, 1.0, len(arr))[:, None]
        colors = (TRAIL_COLOR_OLD * (1 - w) + TRAIL_COLOR_NEW * w).astype(np.uint8)
        self._cloud.points = arr
        self._cloud.colors = colors
        return True
