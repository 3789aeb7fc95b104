"""A URDF in the Viser scene that writes only the joints that moved.

`viser.extras.ViserUrdf` builds the frames and meshes; its `update_cfg` recomputes every link transform through
yourdfpy's forward kinematics (the 36-joint human far more than the Gen3), too much to do for both figures at
30 Hz on a shared CPU. `UrdfView.set` instead writes only the driven revolute joints' frames, each
`origin * rotation(axis, q)` as one quaternion product, and only when a value changed by more than `epsilon`.

The per-joint frame handles come from ViserUrdf's own pairing of joints and frames (its private
`_joint_map_values` / `_joint_frames`, viser 1.1.1); if a viser release drops them, `set` falls back to
`update_cfg`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    import viser.transforms as tf

    return np.asarray(tf.SO3.from_matrix(r).wxyz, dtype=float)


def load_urdf(path: Path, package_dirs: dict[str, Path] | None = None,
              substitute: Callable[[Path], Path | None] | None = None) -> Any:
    """yourdfpy URDF with meshes; `package://<pkg>/...` resolves through `package_dirs[pkg]`, else the file's
    folder (as ViserUrdf does); `substitute(resolved)` may name another file to load in its place (a reduced
    copy of the mesh)."""
    import yourdfpy

    def resolve(fname: str) -> str:
        if fname.startswith("package://") and package_dirs:
            pkg, _, rest = fname[len("package://"):].partition("/")
            if pkg in package_dirs:
                return str(Path(package_dirs[pkg]) / rest)
        return yourdfpy.filename_handler_magic(fname, dir=Path(path).parent)

    def handler(fname: str) -> str:
        resolved = resolve(fname)
        other = substitute(Path(resolved)) if substitute is not None else None
        return resolved if other is None else str(other)

    return yourdfpy.URDF.load(str(path), filename_handler=handler, build_scene_graph=True, load_meshes=True)


class UrdfView:
    """A URDF under `root` (a scene path) with `joints` driven by `set(values)`, values in `joints` order."""

    def __init__(self, server: Any, urdf: Any, root: str, joints: Sequence[str], *,
                 color: tuple[float, ...] | None = None, epsilon: float = 1e-4) -> None:
        from viser.extras import ViserUrdf

        self.root = root
        self.joints = tuple(joints)
        self.epsilon = epsilon
        self._viz = ViserUrdf(server, urdf, root_node_name=root, mesh_color_override=color)
        self._urdf = self._viz._urdf
        names = list(self._urdf.actuated_joint_names)
        missing = [j for j in self.joints if j not in names]
        if missing:
            raise KeyError(f"joints {missing} are not actuated joints of {root}; it has: {', '.join(names)}")
        self._full_index = [names.index(j) for j in self.joints]
        self._full = np.zeros(len(names))
        # ViserUrdf creates its joint frames at the origin and places them only in update_cfg: place every frame
        # (fixed joints included) once; afterwards only the driven joints' rotations change.
        self._viz.update_cfg(self._full)
        self._fast: list[tuple[Any, np.ndarray, np.ndarray]] | None = self._fast_handles()
        self._last: np.ndarray | None = None
        self.updates = 0  # how many times the scene was written (tests: no write when nothing changed)

    def _fast_handles(self) -> list[tuple[Any, np.ndarray, np.ndarray]] | None:
        pairs = getattr(self._viz, "_joint_map_values", None)
        frames = getattr(self._viz, "_joint_frames", None)
        if pairs is None or frames is None or len(pairs) != len(frames):
            return None
        by_name = {}
        for joint, frame in zip(pairs, frames, strict=True):
            by_name.setdefault(joint.name, (joint, frame))
        out = []
        for name in self.joints:
            joint, frame = by_name[name]
            if joint.type not in ("revolute", "continuous") or joint.mimic is not None:
                return None
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
            out.append((frame, _quat_from_matrix(origin[:3, :3]), axis / np.linalg.norm(axis)))
        return out

    def set(self, values: Sequence[float] | np.ndarray) -> bool:
        """Show the driven joints at `values` (rad). Returns False (and writes nothing) when nothing changed."""
        q = np.asarray(values, dtype=float)
        if q.shape != (len(self.joints),) or not np.all(np.isfinite(q)):
            return False
        if self._last is not None and np.max(np.abs(q - self._last)) < self.epsilon:
            return False
        changed = (np.ones(len(q), bool) if self._last is None
                   else np.abs(q - self._last) >= self.epsilon)
        self._last = q.copy()
        self.updates += 1
        if self._fast is None:
            self._full[self._full_index] = q
            self._viz.update_cfg(self._full)
            return True
        for i in np.flatnonzero(changed):
            frame, q_origin, axis = self._fast[i]
            half = 0.5 * q[i]
            frame.wxyz = _quat_mul(q_origin, np.concatenate(([np.cos(half)], np.sin(half) * axis)))
        return True

    @property
    def last(self) -> np.ndarray | None:
        return None if self._last is None else self._last.copy()

    def set_visible(self, visible: bool) -> None:
        self._viz.show_visual = visible

    def remove(self) -> None:
        self._viz.remove()


def timed(fn: Callable[[], Any], n: int = 50) -> float:
    """Mean seconds per call (for the console's own benchmark and tests)."""
    import time

    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n
