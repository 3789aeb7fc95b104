"""The collision and singularity guard of the safety filter: one compiled call per command.

`CollisionGuard.check(q)` takes the command the joint law (`app.robots.safety_kernel`) produced and decides,
against the arm's collision model (`RobotDescription.collision`, `app.robots.collision`) and the workcell (`app.robots.workcell`):

- self pairs closer than `self_threshold` (1 cm) or scene entries closer than `scene_threshold` (2 cm) and
  getting closer: the step is scaled by MoveIt Servo's law (1 at the threshold, falling exponentially to
  0.001 at contact), reported `collision_slowdown:<a>/<b>:<distance m>`;
- a step that would end at contact (`stop_distance`) or cross one anywhere along the straight joint-space
  segment from the last command (no tunnelling: `collision_kernel.segment_clear`) is not sent: the arm holds
  at the last command, reported `collision_stop:<a>/<b>:<distance m>`;
- the tool Jacobian's condition number above `singularity_slowdown` (17) and rising scales the step down
  linearly, reported `singularity_slowdown:<cond>`; past `singularity_stop` (30) and rising: held,
  `singularity_stop:<cond>`.

A step that increases the distance (or lowers the condition number) is never slowed: leaving a near-collision
pose goes at full speed, and from a pose already in contact any step that does not come closer is allowed.
The condition number is the translational (3 x n) Jacobian's: the 6 x n one of a 7-joint arm with a spherical
wrist passes 30 whenever the wrist is straight (J6 near 0), which the operator's wrist crosses all the time and
which is harmless for joint-position commands; the translational one rises only toward the arm's stretched or
folded singularities, where the tool can no longer move in some direction.

Names in reports: self pairs by their links, scene entries as `<link>/<object>`. Not thread-safe: the safety
filter's owner calls it; `set_scene` from the same thread (the servo loop's tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.robots import collision_kernel as ck
from app.robots.collision import CollisionModel
from app.robots.description import RobotDescription
from app.robots.kinematics import Kinematics
from app.robots.workcell import Scene, default_scene

STOP_ANY = ck.STOP_COLLISION | ck.STOP_SINGULAR


@dataclass(frozen=True)
class CollisionConfig:
    self_threshold: float = 0.01  # m: self pairs slow down below this
    scene_threshold: float = 0.02  # m: arm against the workcell
    stop_distance: float = 0.0  # m: a command at or below this distance (or crossing it) is held
    singularity_slowdown: float = 17.0  # condition number where the slow-down starts
    singularity_stop: float = 30.0  # condition number the arm is held before
    max_evaluations: int = 64  # bisections of one step's swept check before it counts as not clear

    def __post_init__(self) -> None:
        for name in ("self_threshold", "scene_threshold"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= ck.FAR / 2):
                raise ValueError(f"CollisionConfig.{name} must be in (0, {ck.FAR / 2}] m, got {value}")
        if not (math.isfinite(self.stop_distance) and 0 <= self.stop_distance < min(self.self_threshold,
                                                                                   self.scene_threshold)):
            raise ValueError(f"CollisionConfig.stop_distance must be >= 0 and below both thresholds, "
                             f"got {self.stop_distance}")
        if not (1.0 <= self.singularity_slowdown < self.singularity_stop and math.isfinite(self.singularity_stop)):
            raise ValueError("CollisionConfig needs 1 <= singularity_slowdown < singularity_stop (finite), got "
                             f"{self.singularity_slowdown}, {self.singularity_stop}")
        if not 1 <= self.max_evaluations <= 4096:
            raise ValueError(f"CollisionConfig.max_evaluations must be in 1..4096, got {self.max_evaluations}")


class CollisionGuard:
    """The per-command collision and singularity check for one arm in one workcell."""

    def __init__(self, model: CollisionModel, scene: Scene, tool_point: np.ndarray,
                 config: CollisionConfig = CollisionConfig()) -> None:
        self.model = model
        self.config = config
        (self.chain, self.capsules, self.hulls, self.hull_ranges, self.pairs, self.scene_capsules,
         self.reach) = model.packed()
        self.tool = np.ascontiguousarray(tool_point, dtype=float)
        self._config = np.array([config.self_threshold, config.scene_threshold, config.stop_distance,
                                 config.singularity_slowdown, config.singularity_stop, config.max_evaluations],
                                dtype=float)
        self.frames = np.zeros((len(model.parents) + 1, 12))
        self.world = np.zeros((len(model.capsules), 6))
        self.info = np.zeros(4)
        self.cond = np.zeros(2)  # [at the last command, at the proposed one]
        self.q_last = np.zeros(len(model.parents))
        self._install(scene)

    # -- the scene -----------------------------------------------------------------------------------------------
    def _install(self, scene: Scene) -> None:
        objects = scene.pack()
        names = [o.name for o in scene.enabled()]
        caps = self.model.capsules
        entries = [(caps[i].link, caps[j].link) for i, j in self.model.pairs]
        entries += [(caps[c].link, name) for c in self.model.scene_capsules for name in names]
        e = len(entries)
        d_last = np.zeros(e)
        ck.distances(self.chain, self.capsules, self.hulls, self.hull_ranges, self.pairs, self.scene_capsules,
                     objects, self.q_last, self.frames, self.world, d_last)
        # one assignment per attribute, no await between them: the next command sees the new scene whole
        self.scene, self.objects, self.entries = scene, objects, tuple(entries)
        self.d_last, self.d_new = d_last, np.zeros(e)
        self.stack = np.zeros((self.config.max_evaluations + 2, e))
        self.bound = np.zeros(e)


    def set_scene(self, scene: Scene) -> None:
        """Check against `scene` from the next command on (distances at the last command recomputed)."""
        self._install(scene)

    # -- state ---------------------------------------------------------------------------------------------------
    def reset(self, q: np.ndarray) -> None:
        """The arm is at `q` (arming, reset): distances and condition number from there."""
        self.q_last[:] = np.asarray(q, dtype=float)
        ck.distances(self.chain, self.capsules, self.hulls, self.hull_ranges, self.pairs, self.scene_capsules,
                     self.objects, self.q_last, self.frames, self.world, self.d_last)
        self.cond[0] = ck.condition_number(self.chain, self.tool, self.frames, self.q_last)

    def check(self, q: np.ndarray) -> int:
        """Check the step from the last command to `q` ((dof,) contiguous float64, replaced in place by what to
        send); returns `collision_kernel.guard`'s status bits (0: unchanged)."""
        return ck.guard(self.chain, self.capsules, self.hulls, self.hull_ranges, self.pairs, self.scene_capsules,
                        self.objects, self.reach, self.tool, self._config, self.q_last, q, self.d_last, self.d_new,
                        self.cond, self.frames, self.world, self.stack, self.bound, self.info)

    @property
    def scale(self) -> float:
        """The velocity scale of the last checked step."""
        return float(self.info[ck.INFO_SCALE])

    def words(self, status: int) -> tuple[str, ...]:
        """The safety actions for `status` (the vocabulary of `app.robots.safety`)."""
        out = []
        entry = int(self.info[ck.INFO_ENTRY])
        where = "/".join(self.entries[entry]) if 0 <= entry < len(self.entries) else "-"
        distance = float(self.info[ck.INFO_DISTANCE])
        cond = float(self.info[ck.INFO_COND])
        if status & ck.STOP_COLLISION:
            out.append(f"collision_stop:{where}:{distance:.4f}")
        elif status & ck.SLOW_COLLISION:
            out.append(f"collision_slowdown:{where}:{distance:.4f}")
        if status & ck.STOP_SINGULAR:
            out.append(f"singularity_stop:{cond:.1f}")
        elif status & ck.SLOW_SINGULAR:
            out.append(f"singularity_slowdown:{cond:.1f}")
        return tuple(out)

    # -- queries (not the hot path) ------------------------------------------------------------------------------
    def distances(self, q: np.ndarray) -> np.ndarray:
        """The signed distances of every entry (`entries`) at `q` (a new array)."""
        out = np.zeros(len(self.entries))
        ck.distances(self.chain, self.capsules, self.hulls, self.hull_ranges, self.pairs, self.scene_capsules,
                     self.objects, np.ascontiguousarray(q, dtype=float), np.zeros_like(self.frames),
                     np.zeros_like(self.world), out)
        return out

    def condition_number(self, q: np.ndarray) -> float:
        return float(ck.condition_number(self.chain, self.tool, np.zeros_like(self.frames),
                                         np.ascontiguousarray(q, dtype=float)))

    def nearest(self, q: np.ndarray) -> tuple[str, str, float]:
        """The entry nearest contact at `q`: (name a, name b, signed distance m)."""
        d = self.distances(q)
        i = int(np.argmin(d))
        return (*self.entries[i], float(d[i]))


def make_guard(description: RobotDescription, scene: Scene | None = None,
               config: CollisionConfig = CollisionConfig()) -> CollisionGuard:
    """The guard for a registered robot in `scene` (default: `workcell.default_scene()`)."""
    kin = Kinematics(description)
    frame = kin.model.frames[kin.tool_id]
    if int(frame.parentJoint) != kin.model.njoints - 1:
        raise ValueError(f"{description.name}: the tool frame must hang on the last joint")
    return CollisionGuard(description.collision, scene if scene is not None else default_scene(),
                          frame.placement.translation.copy(), config)
