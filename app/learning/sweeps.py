"""Correspondence sweeps: does each operator angle move its paired robot joint, smoothly, without wrist spin?

The paper's kinematic correspondence (docs/operator_model.md) pairs six mapped operator angles with robot joints:

=======================  ======================  ============
swept angle              human motion            paired joint
=======================  ======================  ============
``jRightShoulder_x``     shoulder abduction      J1
``jRightShoulder_z``     shoulder flexion        J2
``jRightShoulder_y``     upper-arm rotation      J3
``jRightElbow_z``        elbow flexion           J4
``jRightElbow_y``        forearm pronation       J5
``jRightWrist_z``        wrist flexion           J6
=======================  ======================  ============

`correspondence_sweeps(pipeline, seed, n_poses)` sweeps each of them by +-`SPAN_DEG` (one Xsens angle changes,
the other 11 stay) from `n_poses` random base poses per angle in two sets, and measures every sweep from the
pipeline's joint commands at `STEPS` evenly spaced points:

* **inside**: every frame of the sweep lies inside the operator's comfortable ranges, i.e. the nominal
  correspondence's inverse (`app.operator.model.human_to_robot`) maps it into the robot's training ranges
  (`gen3.TRAINING_RANGES_DEG`, which docs/operator_model.md maps onto abduction -15..90, flexion 60..120,
  rotation -12..72, elbow 0..60, pronation -90..90, wrist flexion -24..72 deg), and at least `AWAY_MIN` of
  the six human motions are `AWAY_DEG` or more from the rest pose (the arm stretched forward). Wrist-flexion
  sweeps are judged from bent wrists: the wrist held flexed near its flexion plane (the robot's alpha = -J7
  in 67.5..90 deg, the way the wrist-flexion actions hold it) and |J6| >= `BENT_WRIST_DEG` at every frame.
* **edge**: the swept motion's base value lies at or beyond one end of its comfortable range (from 5 deg
  inside the edge to 30 deg beyond it, within the arm's natural range), and each other motion is also put at
  or beyond an edge with probability 1/3 (the wrist, swept or not: half of the time straight within 3 deg,
  where J5 and J7 are coaxial, otherwise at or beyond its flexion range). Every frame stays within `app.operator.angles.PLAUSIBLE_RANGES_DEG`.

Base poses are drawn as robot-equivalent configurations (degrees, the edge set also outside the training
ranges) and turned into the 12 angles by the nominal `robot_to_human`, so girdle shares, the carrying angle and
the wrist's pronation share are consistent; the sweep then changes the one Xsens angle alone.

Per sweep, with d_j the successive changes of joint j (degrees, wrapped to +-180) along the sweep:

* **dominant**: the paired joint's path length sum |d_j| is the largest of the seven joints'.
* **monotonic**: the paired joint never moves against its net direction sign(sum d_j) by more than
  `MONOTONIC_TOL_DEG` in total (sum of its steps of the other sign). A joint that does not move at all (a
  saturated output) counts as monotonic.
* **direction**: among the sweeps whose paired joint moves more than `MONOTONIC_TOL_DEG` net, the fraction that
  moves it the way the nominal correspondence does.
* **spin** (null-space wrist spin, degrees per sweep): sum over steps of (|d5| + |d7| - |d5 + d7|) / 2, the
  part of the J5 and J7 changes that cancels in J5 + J7 (it is min(|d5|, |d7|) when they turn against each
  other and 0 when they turn together). Reported for every angle but wrist flexion, where the correspondence
  itself turns J5 against J7 to align J6's axis with the flexion.

A *pipeline* is any callable taking (N, 12) operator angles in degrees to (N, 7) robot joints in radians
(`FastPipeline(bundle).batch`, the baseline's, `nominal_pipeline`, a new model's); it is called once per set
with every frame of every sweep, so it should be batched.

    from app.learning.sweeps import correspondence_sweeps
    report = correspondence_sweeps(FastPipeline(bundle).batch, seed=0, n_poses=200)
    print(report.to_markdown())
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Final

import numpy as np

from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG, index
from app.operator.model import NOMINAL, human_to_robot, robot_to_human, wrap_robot_deg
from app.robots import gen3

Pipeline = Callable[[np.ndarray], np.ndarray]

SPAN_DEG: Final = 15.0  # each angle is swept from base - SPAN_DEG to base + SPAN_DEG
STEPS: Final = 31  # points per sweep (1 deg apart for the default span)
MONOTONIC_TOL_DEG: Final = 0.25
BENT_WRIST_DEG: Final = 15.0
AWAY_DEG: Final = 10.0
AWAY_MIN: Final = 3
N_POSES: Final = 200
#: Fraction of the edge set's other motions put at or beyond an edge too.
EDGE_OTHERS_P: Final = 1.0 / 3.0

#: The targets per set: minimum fractions and maximum spin figures (deg per sweep).
TARGETS: Final[dict[str, dict[str, float]]] = {
    "inside": {"dominant": 0.95, "monotonic": 0.95, "spin_median": 2.0, "spin_p95": 5.0},
    "edge": {"monotonic": 0.95, "spin_p95": 5.0},
}

MOTIONS: Final = ("abduction", "flexion", "rotation", "elbow", "pronation", "wrist flexion")


@dataclass(frozen=True)
class SweptAngle:
    angle: str  # the Xsens angle swept
    motion: str  # one of MOTIONS
    joint: int  # paired robot joint, 0-based


SWEPT: Final[tuple[SweptAngle, ...]] = (
    SweptAngle("jRightShoulder_x", "abduction", 0),
    SweptAngle("jRightShoulder_z", "flexion", 1),
    SweptAngle("jRightShoulder_y", "rotation", 2),
    SweptAngle("jRightElbow_z", "elbow", 3),
    SweptAngle("jRightElbow_y", "pronation", 4),
    SweptAngle("jRightWrist_z", "wrist flexion", 5),
)

# Human motions in their own units (deg): the comfortable range (the training ranges through the nominal
# correspondence) and the arm's natural range (within profiles.ARM_RANGE_DEG and the elbow 0-140,
# shoulder flexion 0-160) that the edge set may reach. Pronation is J5 + J7 halved; wrist flexion is the
# flexion-plane excursion 0.8 * (-J6) at alpha = 90 deg.
_COMFORT: Final = {"abduction": (-15.0, 90.0), "flexion": (60.0, 120.0), "rotation": (-12.0, 72.0),
                   "elbow": (0.0, 60.0), "pronation": (-90.0, 90.0), "wrist flexion": (-24.0, 72.0)}
_NATURAL: Final = {"abduction": (-45.0, 120.0), "flexion": (20.0, 160.0), "rotation": (-45.0, 85.0),
                   "elbow": (-5.0, 140.0), "pronation": (-105.0, 105.0), "wrist flexion": (-55.0, 80.0)}
_EDGE_INSIDE_DEG: Final = 5.0
_EDGE_BEYOND_DEG: Final = 30.0
_STRAIGHT_WRIST_DEG: Final = 3.0
_TRAIN_LO: Final = np.array([r[0] for r in gen3.TRAINING_RANGES_DEG])
_TRAIN_HI: Final = np.array([r[1] for r in gen3.TRAINING_RANGES_DEG])
_REST_HUMAN: Final = robot_to_human(np.deg2rad(np.array(gen3.START_DEG, dtype=float)))


@dataclass(frozen=True)
class SweepRow:
    """The figures of one swept angle in one set (fractions in 0..1, spin in deg per sweep)."""

    set: str  # "inside" or "edge"
    angle: str
    motion: str
    joint: str  # "J1".."J7"
    sweeps: int
    dominant: float
    monotonic: float
    direction: float
    spin_median: float | None  # None for wrist flexion (not a target there)
    spin_p95: float | None
    #: How often each joint moved most (fractions, J1..J7).
    dominant_joints: tuple[float, ...] = field(default=())


@dataclass(frozen=True)
class SweepCheck:
    """One target: `measured` against `limit` (fractions: at least; spin: at most)."""

    set: str
    motion: str
    figure: str
    measured: float
    limit: float

    @property
    def at_most(self) -> bool:
        return self.figure.startswith("spin")

    @property
    def passed(self) -> bool:
        return bool(self.measured <= self.limit) if self.at_most else bool(self.measured >= self.limit)


@dataclass(frozen=True)
class SweepReport:
    """What `correspondence_sweeps` measured: one row per (set, swept angle)."""

    rows: tuple[SweepRow, ...]
    seed: int
    n_poses: int
    span_deg: float
    steps: int
    label: str = "pipeline"

    def row(self, set_name: str, motion: str) -> SweepRow:
        for r in self.rows:
            if r.set == set_name and r.motion == motion:
                return r
        raise KeyError(f"no row for set {set_name!r}, motion {motion!r}")

    def checks(self) -> list[SweepCheck]:
        """Every target of `TARGETS` against this report (spin targets skip wrist flexion)."""
        out = []
        for r in self.rows:
            for figure, limit in TARGETS[r.set].items():
                value = getattr(r, figure)
                if value is None:
                    continue
                out.append(SweepCheck(r.set, r.motion, figure, float(value), limit))
        return out

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks())

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "seed": self.seed, "n_poses": self.n_poses, "span_deg": self.span_deg,
                "steps": self.steps, "rows": [asdict(r) for r in self.rows],
                "passed": self.passed, "misses": [asdict(c) for c in self.checks() if not c.passed]}

    def to_markdown(self) -> str:
        """The table of both sets (percentages; spin in deg per sweep; a target missed is marked MISS)."""
        return sweep_table({self.label: self})


def _mark(value: float | None, set_name: str, figure: str, percent: bool) -> str:
    if value is None:
        return "-"
    text = f"{100 * value:.0f} %" if percent else f"{value:.2f}"
    limit = TARGETS[set_name].get(figure)
    if limit is None:
        return text
    ok = value <= limit if figure.startswith("spin") else value >= limit
    return text if ok else f"**{text}** MISS"


def sweep_table(reports: dict[str, SweepReport]) -> str:
    """One Markdown table of several labelled reports (e.g. the VAE pipeline and the baseline) with targets."""
    lines = [
        "| pipeline | set | swept angle (motion) | paired | sweeps | dominant | monotonic | direction | "
        "spin median (deg) | spin p95 (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|",
        "| *target* | inside | every angle | | | >= 95 % | >= 95 % | | <= 2 | <= 5 |",
        "| *target* | edge | every angle | | | | >= 95 % | | | <= 5 |",
    ]
    for label, rep in reports.items():
        for r in rep.rows:
            lines.append(
                f"| {label} | {r.set} | `{r.angle}` ({r.motion}) | {r.joint} | {r.sweeps} | "
                f"{_mark(r.dominant, r.set, 'dominant', True)} | {_mark(r.monotonic, r.set, 'monotonic', True)} | "
                f"{100 * r.direction:.0f} % | {_mark(r.spin_median, r.set, 'spin_median', False)} | "
                f"{_mark(r.spin_p95, r.set, 'spin_p95', False)} |")
    return "\n".join(lines)


# -- base poses ---------------------------------------------------------------------------------------------------
def _robot_params(motion: str, value: np.ndarray, q: np.ndarray) -> None:
    """Write a human motion value (deg) into robot-equivalent configurations q (..., 7 deg) in place."""
    g = NOMINAL.gains
    if motion == "abduction":
        q[..., 0] = value / g[0]
    elif motion == "flexion":
        q[..., 1] = 90.0 - (value - 90.0) / g[1]
    elif motion == "rotation":
        q[..., 2] = value / g[2]
    elif motion == "elbow":
        q[..., 3] = -60.0 - value / g[3]
    elif motion == "pronation":
        q[..., 4] = value / g[4] - q[..., 6]
    else:  # wrist flexion in the flexion plane: alpha = 90 deg
        pron = q[..., 4] + q[..., 6]
        q[..., 6] = -90.0
        q[..., 4] = pron + 90.0
        q[..., 5] = -value / g[5]


def _motion_values(q: np.ndarray) -> np.ndarray:
    """(..., 7) robot-equivalent degrees -> (..., 6) human motion values in `MOTIONS` order (nominal gains)."""
    g = NOMINAL.gains
    alpha = np.deg2rad(-q[..., 6])
    return np.stack([g[0] * q[..., 0], 90.0 + g[1] * (90.0 - q[..., 1]), g[2] * q[..., 2],
                     g[3] * (-60.0 - q[..., 3]), g[4] * (q[..., 4] + q[..., 6]),
                     g[5] * -q[..., 5] * np.sin(alpha)], axis=-1)


def _uniform_training(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(_TRAIN_LO, _TRAIN_HI, size=(n, 7))


def _edge_value(rng: np.random.Generator, motion: str, n: int) -> np.ndarray:
    lo, hi = _COMFORT[motion]
    nat_lo, nat_hi = _NATURAL[motion]
    beyond = rng.uniform(-_EDGE_INSIDE_DEG, _EDGE_BEYOND_DEG, size=n)
    high = rng.random(n) < 0.5
    return np.where(high, np.minimum(hi + beyond, nat_hi), np.maximum(lo - beyond, nat_lo))


def _candidates(rng: np.random.Generator, sw: SweptAngle, set_name: str, n: int) -> np.ndarray:
    """(n, 7) robot-equivalent base configurations (deg) for sweeps of `sw` in `set_name`."""
    q = _uniform_training(rng, n)
    if set_name == "inside":
        if sw.motion == "wrist flexion":  # a bent wrist held near its flexion plane
            q[:, 6] = rng.uniform(-90.0, -67.5, size=n)
        return q
    for motion in MOTIONS:
        if motion == sw.motion:
            chosen = np.ones(n, bool)
        else:
            chosen = rng.random(n) < EDGE_OTHERS_P
        if not chosen.any():
            continue
        if motion == "wrist flexion":
            straight = chosen & (rng.random(n) < 0.5)
            q[straight, 5] = rng.uniform(-_STRAIGHT_WRIST_DEG, _STRAIGHT_WRIST_DEG, size=int(straight.sum()))
            chosen = chosen & ~straight
        sub = q[chosen]
        _robot_params(motion, _edge_value(rng, motion, len(sub)), sub)
        q[chosen] = sub
    return q


def _sweep_frames(base_angles: np.ndarray, sw: SweptAngle, span: float, steps: int) -> np.ndarray:
    """(n, 12) base angles -> (n, steps, 12) frames with the swept angle from -span to +span about its base."""
    offsets = np.linspace(-span, span, steps)
    frames = np.repeat(base_angles[:, None, :], steps, axis=1)
    frames[:, :, index(sw.angle)] += offsets[None, :]
    return frames


def _accept(frames: np.ndarray, q_base: np.ndarray, sw: SweptAngle, set_name: str) -> np.ndarray:
    """(n,) bool: the sweeps that belong to `set_name` (see the module docstring)."""
    n, steps, _ = frames.shape
    ok = np.all((frames >= PLAUSIBLE_LOW_DEG) & (frames <= PLAUSIBLE_HIGH_DEG), axis=(1, 2))
    if set_name != "inside":
        return ok
    ref = np.repeat(np.deg2rad(q_base)[:, None, :], steps, axis=1)
    q = wrap_robot_deg(np.rad2deg(human_to_robot(frames, reference_q=ref)))
    ok &= np.all((q >= _TRAIN_LO - 1e-6) & (q <= _TRAIN_HI + 1e-6), axis=(1, 2))
    away = np.abs(_motion_values(q_base) - _motion_values(np.array(gen3.START_DEG, dtype=float))) >= AWAY_DEG
    ok &= away.sum(axis=1) >= AWAY_MIN
    if sw.motion == "wrist flexion":
        ok &= np.all(np.abs(q[..., 5]) >= BENT_WRIST_DEG, axis=1)
    return ok


def base_poses(sw: SweptAngle, set_name: str, n_poses: int, rng: np.random.Generator,
               max_rounds: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """`n_poses` accepted sweeps of `sw`: (frames (n, STEPS, 12) deg, base configurations (n, 7) deg)."""
    frames_out: list[np.ndarray] = []
    q_out: list[np.ndarray] = []
    have = 0
    for _ in range(max_rounds):
        q = _candidates(rng, sw, set_name, max(4 * n_poses, 64))
        frames = _sweep_frames(robot_to_human(np.deg2rad(q)), sw, SPAN_DEG, STEPS)
        keep = _accept(frames, q, sw, set_name)
        frames_out.append(frames[keep])
        q_out.append(q[keep])
        have += int(keep.sum())
        if have >= n_poses:
            break
    else:
        raise RuntimeError(f"found only {have} of {n_poses} {set_name} base poses for {sw.angle}")
    return np.concatenate(frames_out)[:n_poses], np.concatenate(q_out)[:n_poses]


# -- measures -----------------------------------------------------------------------------------------------------
def sweep_measures(q_rad: np.ndarray, joint: int) -> dict[str, np.ndarray]:
    """(n, steps, 7) joint commands along n sweeps -> per-sweep measures of the module docstring.

    Returns `path` (n, 7) path lengths (deg), `net` (n,) the paired joint's net change (deg), `dominant`,
    `monotonic` (n,) bools and `spin` (n,) deg.
    """
    d = np.rad2deg(np.diff(np.asarray(q_rad, dtype=float), axis=1))
    d = (d + 180.0) % 360.0 - 180.0  # (n, steps - 1, 7)
    path = np.abs(d).sum(axis=1)
    dp = d[:, :, joint]
    net = dp.sum(axis=1)
    against = np.where(net[:, None] >= 0, np.maximum(-dp, 0.0), np.maximum(dp, 0.0)).sum(axis=1)
    d5, d7 = d[:, :, 4], d[:, :, 6]
    spin = (0.5 * (np.abs(d5) + np.abs(d7) - np.abs(d5 + d7))).sum(axis=1)
    return {"path": path, "net": net, "dominant": path.argmax(axis=1) == joint,
            "monotonic": against <= MONOTONIC_TOL_DEG, "spin": spin}


def _run(pipeline: Pipeline, frames: np.ndarray) -> np.ndarray:
    n, steps, _ = frames.shape
    q = np.asarray(pipeline(frames.reshape(-1, 12)), dtype=float)
    if q.shape != (n * steps, 7):
        raise ValueError(f"the pipeline returned shape {q.shape} for {n * steps} frames; expected (N, 7) radians")
    return q.reshape(n, steps, 7)


def nominal_pipeline(angles_deg: np.ndarray) -> np.ndarray:
    """The nominal correspondence's inverse as a pipeline (alpha = 0 where the wrist is straight)."""
    return human_to_robot(np.asarray(angles_deg, dtype=float))


def correspondence_sweeps(pipeline: Pipeline, seed: int = 0, n_poses: int = N_POSES, *,
                          sets: Sequence[str] = ("inside", "edge"), label: str = "pipeline") -> SweepReport:
    """Sweep each mapped angle from `n_poses` base poses per set; see the module docstring for every definition.

    The base poses depend on `seed` and `n_poses` only, so two pipelines measured with one seed see the same
    sweeps.
    """
    if n_poses < 1:
        raise ValueError(f"n_poses must be at least 1, got {n_poses}")
    unknown = set(sets) - set(TARGETS)
    if unknown:
        raise ValueError(f"unknown sweep sets {sorted(unknown)}; valid: {', '.join(TARGETS)}")
    rows = []
    for set_name in sets:
        for k, sw in enumerate(SWEPT):
            rng = np.random.default_rng([seed, list(TARGETS).index(set_name), k])
            frames, _ = base_poses(sw, set_name, n_poses, rng)
            m = sweep_measures(_run(pipeline, frames), sw.joint)
            ref = sweep_measures(nominal_pipeline(frames.reshape(-1, 12)).reshape(frames.shape[0], STEPS, 7),
                                 sw.joint)
            moved = np.abs(m["net"]) > MONOTONIC_TOL_DEG
            right = np.sign(m["net"]) == np.sign(ref["net"])
            spin = None if sw.motion == "wrist flexion" else m["spin"]
            rows.append(SweepRow(
                set=set_name, angle=sw.angle, motion=sw.motion, joint=f"J{sw.joint + 1}", sweeps=len(frames),
                dominant=float(m["dominant"].mean()), monotonic=float(m["monotonic"].mean()),
                direction=float(right[moved].mean()) if moved.any() else float("nan"),
                spin_median=None if spin is None else float(np.median(spin)),
                spin_p95=None if spin is None else float(np.percentile(spin, 95)),
                dominant_joints=tuple(float(np.mean(m["path"].argmax(axis=1) == j)) for j in range(7))))
    return SweepReport(rows=tuple(rows), seed=seed, n_poses=n_poses, span_deg=SPAN_DEG, steps=STEPS, label=label)
