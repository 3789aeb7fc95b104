"""Reachability: which tool poses a mapping reaches at all from the operator's input ranges.

A mapping only produces the commands that some operator angles inside its input ranges map to (past them the
served pipeline clamps, `app.learning.input_ranges`). For each target configuration q* this searches the 12
operator angles inside those ranges for q*'s tool pose:

* **optimiser**: projected Adam on the differentiable torch copy of the pipeline (`DifferentiablePipeline`:
  clamp-free mapper or baseline -> decoder step 0 -> atan2 -> `TorchToolPose`), each step followed by a clamp
  into the ranges, the learning rate decaying on a cosine from `LR_DEG` to a twentieth of it over `STEPS`
  steps, from `STARTS` starts per target: the nominal correspondence's image of q* (what a person mimicking
  q* would show, clamped into the ranges) and `STARTS - 1` points drawn uniformly in the ranges;
* **objectives**, one search each: the position error (1 cm units) squared plus the approach-axis distance
  |z - z*| (0.245 units: cos 0.97) squared, and the position error squared plus the rotation distance
  ||R - R*||_F (0.2465 units: 10 deg) squared;
* **verification**: every search's final angles are run through the *served* pipeline (`FastPipeline`,
  float64, with its clamp) and `Kinematics`; a target is **reached (axis)** when some final angles put the tool
  within `POSITION_CM` of its position with a tool-axis cosine of at least `COSINE`, and **reached (pose)**
  within `POSITION_CM` and `ANGLE_DEG` of its full orientation.

Target sets: `held_out_configurations`, held-out configurations of the robot dataset's test split inside the
paper's training ranges; `wide_configurations`, random configurations within the Gen3's own joint limits whose
arm clears itself and the workcell (the table, the operator's keep-out box) with the tool in front of the
operator (x > 0: ahead of the base, the way the stretched arm and the operator face).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import torch

from app.learning.input_ranges import InputRanges
from app.learning.torch_kinematics import TorchToolPose
from app.learning.training.losses import FrozenDecoder
from app.learning.vae import features_to_angles
from app.operator.model import NOMINAL, robot_to_human, wrap_robot_deg
from app.robots import gen3
from app.robots.kinematics import Kinematics

#: What "reached" means: the tool within this distance of the target's position (cm) ...
POSITION_CM: Final = 1.0
#: ... and its approach (z) axis at least this cosine from the target's ...
COSINE: Final = 0.97
#: ... or, for the full pose, its orientation within this angle (deg) of the target's.
ANGLE_DEG: Final = 10.0
STARTS: Final = 8
STEPS: Final = 300
LR_DEG: Final = 2.0
#: Targets per optimiser batch (their starts together), to bound the memory of one step.
CHUNK: Final = 256
#: Bins of the failure breakdown (deg): |J6| (the wrist's bend), J5 and J7 (wrapped about their training
#: ranges' middles), and the approach axis' elevation (+90: the tool points up).
J6_BINS: Final = (0.0, 10.0, 30.0, 60.0, 90.0, 180.0)
J5_BINS: Final = (-180.0, -90.0, 0.0, 90.0, 180.0, 360.0)
J7_BINS: Final = (-180.0, -90.0, -45.0, 0.0, 180.0)
ELEVATION_BINS: Final = (-90.0, -45.0, -15.0, 15.0, 45.0, 90.0)

#: (N, 12) degrees -> (N, 7) radians, batched: what the served pipeline commands.
Served = Callable[[np.ndarray], np.ndarray]


class DifferentiablePipeline(torch.nn.Module):
    """A bundle's mapper (or baseline) and decoder step 0 as one torch function of the operator angles (deg),
    without the clamp (the search keeps its angles inside the ranges itself); no parameter is trained."""

    def __init__(self, bundle: Any, use_baseline: bool = False) -> None:
        super().__init__()
        net = bundle.baseline if use_baseline else bundle.mapper
        if net is None:
            raise ValueError(f"bundle {bundle.id} has no {'baseline' if use_baseline else 'mapper'}")
        import copy

        self.net = copy.deepcopy(net).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.decoder = None if use_baseline else FrozenDecoder(bundle.vae)

    def forward(self, angles_deg: torch.Tensor) -> torch.Tensor:
        a = torch.deg2rad(angles_deg)
        feats = self.net(torch.cat([torch.cos(a), torch.sin(a)], dim=1))
        return features_to_angles(feats if self.decoder is None else self.decoder(feats))


@dataclass
class ReachResult:
    """Per target: the best verified position error (cm) and orientation figures of each search, and whether it
    was reached. `axis_*`: the search on position and approach axis; `pose_*`: on position and full rotation."""

    q: np.ndarray  # (N, 7) rad, the targets
    axis_cm: np.ndarray  # (N,) best position error among the axis search's candidates that ...
    axis_cos: np.ndarray  # (N,) ... and their approach cosine (the candidate that minimises the objective)
    pose_cm: np.ndarray
    pose_deg: np.ndarray  # (N,) rotation angle (deg) of the pose search's best candidate
    reached_axis: np.ndarray  # (N,) bool
    reached_pose: np.ndarray  # (N,) bool
    #: (N,) bool: reached (axis) by the search from the nominal start alone, the pose a person mimicking the
    #: target would show: whether the target lies in reach of that pose, not only somewhere in the ranges
    local_axis: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    angles: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 12)))  # (N, 12) axis search's best

    def summary(self) -> dict[str, Any]:
        return {"targets": int(len(self.q)), "reached_axis": float(self.reached_axis.mean()),
                "reached_pose": float(self.reached_pose.mean()),
                "reached_axis_from_nominal": float(self.local_axis.mean()) if len(self.local_axis) else float("nan"),
                "axis_cm_median": float(np.median(self.axis_cm)), "axis_cm_p95": float(np.percentile(self.axis_cm, 95)),
                "axis_cos_median": float(np.median(self.axis_cos)),
                "axis_cos_p5": float(np.percentile(self.axis_cos, 5)),
                "pose_cm_median": float(np.median(self.pose_cm)), "pose_deg_median": float(np.median(self.pose_deg)),
                "pose_deg_p95": float(np.percentile(self.pose_deg, 95))}


# -- targets ------------------------------------------------------------------------------------------------------
def inside_training_ranges(q_rad: np.ndarray) -> np.ndarray:
    """(N,) bool: every joint inside the paper's training ranges (continuous joints wrapped about their middle)."""
    j = wrap_robot_deg(np.rad2deg(np.asarray(q_rad, dtype=float)))
    lo = np.array([r[0] for r in gen3.TRAINING_RANGES_DEG])
    hi = np.array([r[1] for r in gen3.TRAINING_RANGES_DEG])
    return np.all((j >= lo - 1e-9) & (j <= hi + 1e-9), axis=-1)


def held_out_configurations(robot_dataset: Any, n: int = 500, seed: int = 0) -> np.ndarray:
    """(n, 7) rad: distinct configurations (step 0 of the windows) of the robot dataset's test split, inside the
    paper's training ranges, drawn without replacement; fewer when the split holds fewer."""
    windows = np.asarray(robot_dataset.windows[robot_dataset.split == 2][:, 0], dtype=np.float64)
    if len(windows) == 0:
        raise ValueError("the robot dataset has no test windows (split == 2)")
    q = np.arctan2(windows[:, 7:], windows[:, :7])
    q = q[inside_training_ranges(q)]
    rng = np.random.default_rng(seed)
    return q[np.sort(rng.choice(len(q), size=min(n, len(q)), replace=False))]


def wide_configurations(n: int = 500, seed: int = 0, description: Any = None) -> np.ndarray:
    """(n, 7) rad: configurations drawn uniformly within the Gen3's joint limits (the continuous joints over one
    turn) whose arm clears itself and the default workcell (signed distances > 0), with the tool above the table
    (z > 0) and in front of the operator (x > 0)."""
    from app.robots.collision_guard import make_guard
    from app.robots.description import get_robot

    desc = description or get_robot("gen3")
    kin = Kinematics(desc)
    guard = make_guard(desc)
    lo = np.where(desc.continuous, -np.pi, desc.lower)
    hi = np.where(desc.continuous, np.pi, desc.upper)
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        p = kin.tool_position(q)
        if p[0] > 0.0 and p[2] > 0.0 and np.all(guard.distances(q) > 0.0):
            out.append(q)
    return np.array(out)


def nominal_start(q_rad: np.ndarray, ranges: InputRanges) -> np.ndarray:
    """(N, 12) deg: what a person mimicking each configuration through the nominal correspondence shows, clamped
    into the ranges."""
    return ranges.clamp(robot_to_human(q_rad, NOMINAL))


# -- the search ---------------------------------------------------------------------------------------------------
def _pose_terms(pos: torch.Tensor, rot: torch.Tensor, t_pos: torch.Tensor, t_rot: torch.Tensor, full: bool
                ) -> torch.Tensor:
    """The normalised objective per row: (position error / 1 cm)^2 + (orientation distance / its threshold)^2."""
    d = ((pos - t_pos).norm(dim=1) / (POSITION_CM / 100.0)) ** 2
    if full:
        o = (rot - t_rot).flatten(1).norm(dim=1) / (2.0 * math.sqrt(2.0) * math.sin(math.radians(ANGLE_DEG) / 2))
    else:
        o = (rot[:, :, 2] - t_rot[:, :, 2]).norm(dim=1) / math.sqrt(2.0 * (1.0 - COSINE))
    return d + o ** 2


def _search(pipe: torch.nn.Module, fk: TorchToolPose, starts: torch.Tensor, t_pos: torch.Tensor,
            t_rot: torch.Tensor, low: torch.Tensor, high: torch.Tensor, full: bool, steps: int, lr: float
            ) -> torch.Tensor:
    """Projected Adam from `starts` (M, 12) deg; returns the final angles (M, 12)."""
    a = starts.clone().requires_grad_(True)
    opt = torch.optim.Adam([a], lr=lr)
    for step in range(steps):
        for g in opt.param_groups:
            g["lr"] = lr * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * step / max(1, steps - 1))))
        pos, rot = fk(pipe(a))
        loss = _pose_terms(pos, rot, t_pos, t_rot, full).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            a.copy_(torch.maximum(torch.minimum(a, high), low))
    return a.detach()


def _verify(kin: Kinematics, served: Served, angles: np.ndarray, q_target: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position error cm, approach cosine, rotation angle deg) of the served pipeline at `angles` against the
    targets, row by row."""
    q = served(angles)
    cm = np.empty(len(q))
    cos = np.empty(len(q))
    deg = np.empty(len(q))
    for i, (a, b) in enumerate(zip(q, q_target, strict=True)):
        pa, pb = kin.tool_pose(a), kin.tool_pose(b)
        cm[i] = 100.0 * np.linalg.norm(pa.translation - pb.translation)
        cos[i] = float(pa.rotation[:, 2] @ pb.rotation[:, 2])
        c = (np.trace(pa.rotation.T @ pb.rotation) - 1.0) / 2.0
        deg[i] = math.degrees(math.acos(min(1.0, max(-1.0, c))))
    return cm, cos, deg


def _best_of(final: np.ndarray, cm: np.ndarray, cos: np.ndarray, deg: np.ndarray, starts: int, full: bool
             ) -> tuple[np.ndarray, ...]:
    """Per target (its `starts` consecutive candidates): (position error, cosine, rotation angle, reached,
    angles, reached from the nominal start) of its best candidate: among those that reach it when some do
    (smallest objective), else among all."""
    ok = (cm <= POSITION_CM) & ((deg <= ANGLE_DEG) if full else (cos >= COSINE))
    orientation = (deg / ANGLE_DEG) ** 2 if full else (1.0 - cos) / (1.0 - COSINE)
    objective = ((cm / POSITION_CM) ** 2 + orientation).reshape(-1, starts)
    ok_rows = ok.reshape(-1, starts)
    reached = ok_rows.any(axis=1)
    j = np.argmin(np.where(ok_rows | ~reached[:, None], objective, np.inf), axis=1) + starts * np.arange(len(reached))
    return cm[j], cos[j], deg[j], reached, final[j], ok_rows[:, 0]


def reachability(pipe: torch.nn.Module, served: Served, ranges: InputRanges, q_targets: np.ndarray, *,
                 kin: Kinematics | None = None, starts: int = STARTS, steps: int = STEPS, lr: float = LR_DEG,
                 seed: int = 0) -> ReachResult:
    """Search the ranges for each target's tool pose (module docstring); `pipe` is the differentiable copy of
    `served`, (M, 12) deg tensor -> (M, 7) rad."""
    from app.robots.description import get_robot

    kin = kin or Kinematics(get_robot("gen3"))
    fk = TorchToolPose(kin)
    q_t = np.asarray(q_targets, dtype=np.float64)
    n = len(q_t)
    rng = np.random.default_rng(seed)
    low, high = torch.as_tensor(ranges.low, dtype=torch.float32), torch.as_tensor(ranges.high, dtype=torch.float32)
    begin = np.empty((n, starts, 12))
    begin[:, 0] = nominal_start(q_t, ranges)
    begin[:, 1:] = rng.uniform(ranges.low, ranges.high, size=(n, starts - 1, 12))
    with torch.no_grad():
        t_pos, t_rot = fk(torch.as_tensor(q_t, dtype=torch.float32))
    best: dict[bool, tuple[np.ndarray, ...]] = {}
    for full in (False, True):
        parts = []
        for c0 in range(0, n, CHUNK):
            idx = np.arange(c0, min(n, c0 + CHUNK))
            s = torch.as_tensor(begin[idx].reshape(-1, 12), dtype=torch.float32)
            rep = torch.as_tensor(np.repeat(idx - c0, starts))
            final = _search(pipe, fk, s, t_pos[idx][rep], t_rot[idx][rep], low, high, full, steps, lr).double().numpy()
            verified = _verify(kin, served, final, np.repeat(q_t[idx], starts, axis=0))
            parts.append(_best_of(final, *verified, starts, full))
        best[full] = tuple(np.concatenate(column) for column in zip(*parts, strict=True))
    a_cm, a_cos, _, a_ok, a_found, a_local = best[False]
    p_cm, _, p_deg, p_ok, _, _ = best[True]
    return ReachResult(q=q_t, axis_cm=a_cm, axis_cos=a_cos, pose_cm=p_cm, pose_deg=p_deg, reached_axis=a_ok,
                       reached_pose=p_ok, local_axis=a_local, angles=a_found)


def bundle_reachability(bundle: Any, q_targets: np.ndarray, *, use_baseline: bool = False, seed: int = 0,
                        starts: int = STARTS, steps: int = STEPS) -> ReachResult:
    """`reachability` of a bundle's VAE pipeline (or its baseline) as served, inside its input ranges."""
    from app.learning.fast_inference import FastPipeline

    served = FastPipeline(bundle, use_baseline=use_baseline)
    return reachability(DifferentiablePipeline(bundle, use_baseline), served.batch, served.ranges, q_targets,
                        seed=seed, starts=starts, steps=steps)


# -- where it fails -------------------------------------------------------------------------------------------------
def approach_elevation_deg(kin: Kinematics, q_rad: np.ndarray) -> np.ndarray:
    """(N,) the elevation (deg) of each configuration's tool approach axis: +90 points up, -90 down."""
    z = np.array([kin.tool_pose(q).rotation[:, 2] for q in q_rad])
    return np.degrees(np.arcsin(np.clip(z[:, 2], -1.0, 1.0)))


def breakdown(result: ReachResult, kin: Kinematics | None = None) -> dict[str, list[dict[str, Any]]]:
    """{region: [{"bin": label, "targets": n, "reached_axis": share, "reached_pose": share}]} over |J6|, J5, J7
    (deg, wrapped about their training-range middles) and the approach axis' elevation."""
    from app.robots.description import get_robot

    kin = kin or Kinematics(get_robot("gen3"))
    j = wrap_robot_deg(np.rad2deg(result.q))
    values = {"|J6|": np.abs(j[:, 5]), "J5": j[:, 4], "J7": j[:, 6],
              "approach elevation": approach_elevation_deg(kin, result.q)}
    bins = {"|J6|": J6_BINS, "J5": J5_BINS, "J7": J7_BINS, "approach elevation": ELEVATION_BINS}
    out: dict[str, list[dict[str, Any]]] = {}
    for name, v in values.items():
        edges = bins[name]
        rows = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (v >= lo) & (v < hi) if hi != edges[-1] else (v >= lo) & (v <= hi)
            if m.any():
                rows.append({"bin": f"{lo:g}..{hi:g}", "targets": int(m.sum()),
                             "reached_axis": float(result.reached_axis[m].mean()),
                             "reached_pose": float(result.reached_pose[m].mean())})
        out[name] = rows
    return out

