"""The robot trajectory dataset: the paper's Kinova trajectory set, with our own planner instead of MoveIt.

For each of N trajectories: two random tool poses reachable with the joints inside the paper's training ranges
(a configuration sampled uniformly inside the ranges gives the pose; IK from the middle of the ranges then
solves it again, as a planner given only the pose would, and the solution must lie inside the ranges), a
straight joint-space plan between the two IK solutions timed within the velocity and acceleration limits
(`app.robots.planning`), resampled at 10 Hz, encoded as 14 (cos, sin) features and cut into overlapping
2-step windows `[2, 14]` - the GRU-VAE's training samples.

Every trajectory draws from its own child seed, so the result depends on the seed only, not on the number of
worker processes. Trajectories, not windows, are split into train / val / test (80 / 10 / 10), so no
validation window shares a trajectory with a training window.

    embody dataset robot                 # 500 trajectories -> data/robot_trajectories.safetensors
    embody dataset robot -n 50 --out /tmp/small.safetensors
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.core.cpus import usable_cpus
from app.core.errors import DatasetError
from app.core.paths import data_dir
from app.learning.dataset_io import load_dataset, save_dataset
from app.learning.features import robot_features
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics
from app.robots.planning import plan_joint_trajectory, resample

FORMAT = "embody-robot-dataset"
VERSION = 1
#: Bumped whenever the generation changes in a way that changes the arrays for the same seed.
GENERATOR_VERSION = 1
DEFAULT_FILENAME = "robot_trajectories.safetensors"
SPLITS = ("train", "val", "test")  # split codes 0, 1, 2
SPLIT_FRACTIONS = (0.8, 0.1, 0.1)
WINDOW = 2  # time steps per VAE window
#: Poses whose IK cannot be solved inside the training ranges are resampled; this many failures in a row for
#: one trajectory means something is wrong with the description, not bad luck.
MAX_POSE_ATTEMPTS = 50
#: Slack (rad) when checking an IK solution against the training ranges (IK clips to the hard limits only).
RANGE_TOLERANCE = 1e-6


def default_path() -> Path:
    return data_dir() / DEFAULT_FILENAME


ARRAY_NAMES = ("windows", "split", "traj_id", "q", "traj_offsets", "start_end_poses")


@dataclass
class RobotDataset:
    """A loaded robot dataset: the arrays of the file, its metadata and content hash."""

    windows: np.ndarray  # (N, 2, 14) float32, [cos q..., sin q...] at two consecutive 10 Hz samples
    split: np.ndarray  # (N,) uint8, 0 train, 1 val, 2 test (per window, from its trajectory)
    traj_id: np.ndarray  # (N,) int32, the trajectory each window comes from
    q: np.ndarray  # (M, 7) float32, rad, every resampled joint vector, trajectories concatenated
    traj_offsets: np.ndarray  # (T+1,) int64, trajectory i is q[traj_offsets[i]:traj_offsets[i+1]]
    start_end_poses: np.ndarray  # (T, 2, 6) float32, (x, y, z [m], roll, pitch, yaw [rad]) of start and end
    metadata: dict[str, Any] = field(default_factory=dict)
    content_hash: str = ""
    path: Path | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The file's arrays by name (what `content_hash` covers)."""
        return {name: getattr(self, name) for name in ARRAY_NAMES}

    @property
    def n_trajectories(self) -> int:
        return len(self.traj_offsets) - 1

    def split_windows(self, name: str) -> np.ndarray:
        """(n, 2, 14) windows of one split ("train", "val" or "test")."""
        return self.windows[self.split == _split_code(name)]

    def trajectory(self, i: int) -> np.ndarray:
        """(M_i, 7) joint angles (rad) of trajectory `i`."""
        return self.q[self.traj_offsets[i]:self.traj_offsets[i + 1]]

    def trajectory_split(self) -> np.ndarray:
        """(T,) uint8 split code of every trajectory (also those too short to give a window)."""
        codes = np.asarray(self.metadata.get("trajectory_split", []), dtype=np.uint8)
        if len(codes) != self.n_trajectories:
            raise DatasetError("metadata lacks a split for every trajectory")
        return codes


def _split_code(name: str) -> int:
    try:
        return SPLITS.index(name)
    except ValueError:
        raise ValueError(f"unknown split {name!r}; splits: {', '.join(SPLITS)}") from None


# -- one trajectory (runs in a worker process) ---------------------------------------------------------------------
_KINEMATICS: dict[str, Any] = {}


def _kinematics(robot: str):
    """One `Kinematics` per process and robot (it is not thread-safe and costs a URDF parse to build)."""
    if robot not in _KINEMATICS:
        _KINEMATICS[robot] = Kinematics(get_robot(robot))
    return _KINEMATICS[robot]


def _pose_vector(pose) -> np.ndarray:
    import pinocchio as pin

    return np.concatenate([pose.translation, pin.rpy.matrixToRpy(pose.rotation)])


def _reachable_configuration(kin, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """(IK solution, its pose vector, attempts): a random pose solved back into the training ranges."""
    lo, hi = kin.desc.training_bounds()
    mid = (lo + hi) / 2.0
    for attempt in range(1, MAX_POSE_ATTEMPTS + 1):
        target = kin.tool_pose(rng.uniform(lo, hi))
        result = kin.ik(target, mid, posture=mid, damping=1e-2, max_step=0.5)
        inside = np.all(result.q >= lo - RANGE_TOLERANCE) and np.all(result.q <= hi + RANGE_TOLERANCE)
        if not (result.success and inside):
            result = kin.ik_with_restarts(target, mid, rng, lower=lo, upper=hi, posture=mid, damping=1e-2,
                                          max_step=0.5)
        if result.success:
            return np.clip(result.q, lo, hi), _pose_vector(target), attempt
    raise DatasetError(f"{kin.desc.name}: no IK solution inside the training ranges after {MAX_POSE_ATTEMPTS} "
                       "random poses; check the description's training ranges")


def _trajectory(job: tuple[str, int, int, float]) -> tuple[int, np.ndarray, np.ndarray, int]:
    """(index, resampled q (M, dof), start/end poses (2, 6), pose attempts) of trajectory `index`."""
    robot, seed, index, rate_hz = job
    rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(index,)))
    kin = _kinematics(robot)
    q_start, pose_start, tries_start = _reachable_configuration(kin, rng)
    q_end, pose_end, tries_end = _reachable_configuration(kin, rng)
    times, q_plan = plan_joint_trajectory(q_start, q_end, np.array(kin.desc.velocity_limits),
                                          np.array(kin.desc.acceleration_limits))
    _, q = resample(times, q_plan, rate_hz)
    return index, q, np.stack([pose_start, pose_end]), tries_start + tries_end


# -- the whole set ---------------------------------------------------------------------------------------------------
def _worker_count(workers: int, n: int) -> int:
    if workers <= 0:
        workers = usable_cpus()
    return max(1, min(workers, n))


def _split_trajectories(n: int, seed: int) -> np.ndarray:
    """(n,) uint8 split code per trajectory: a seeded permutation cut 80 / 10 / 10."""
    n_train = round(SPLIT_FRACTIONS[0] * n)
    n_val = round(SPLIT_FRACTIONS[1] * n)
    order = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(2**31,))).permutation(n)
    codes = np.full(n, 2, dtype=np.uint8)
    codes[order[:n_train]] = 0
    codes[order[n_train:n_train + n_val]] = 1
    return codes


def _run_jobs(jobs: list[tuple[str, int, int, float]], workers: int, progress: bool) -> list[tuple]:
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc="trajectories", unit="traj", disable=not progress, file=sys.stderr)
    results: list[tuple] = [None] * len(jobs)  # type: ignore[list-item]
    try:
        if workers == 1:
            for job in jobs:
                out = _trajectory(job)
                results[out[0]] = out
                bar.update()
        else:
            # fork: the workers start in milliseconds and build their own Kinematics on first use.
            method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
            chunk = max(1, len(jobs) // (workers * 8))
            with mp.get_context(method).Pool(workers) as pool:
                for out in pool.imap_unordered(_trajectory, jobs, chunksize=chunk):
                    results[out[0]] = out
                    bar.update()
    finally:
        bar.close()
    return results


def generate_robot_dataset(
    n: int = 500,
    seed: int = 0,
    robot: str = "gen3",
    rate_hz: float = 10.0,
    workers: int = 0,
    progress: bool = True,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays, metadata) of the dataset described in the module docstring; `workers=0`: one per core.

    The arrays are the ones `save_dataset` stores and `RobotDataset` holds; the result is the same for a seed
    whatever `workers` is.
    """
    if n < 1:
        raise ValueError(f"need at least one trajectory, got n={n}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    desc = get_robot(robot)
    jobs = [(robot, int(seed), i, float(rate_hz)) for i in range(n)]
    results = _run_jobs(jobs, _worker_count(workers, n), progress)

    traj_split = _split_trajectories(n, seed)
    qs = [r[1] for r in results]
    lengths = np.array([len(q) for q in qs], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    q_all = np.concatenate(qs).astype(np.float32)
    windows, traj_ids = [], []
    for i, q in enumerate(qs):
        feats = robot_features(q)  # (M_i, 14)
        if len(feats) < WINDOW:
            continue
        windows.append(np.stack([feats[k:len(feats) - WINDOW + 1 + k] for k in range(WINDOW)], axis=1))
        traj_ids.append(np.full(len(feats) - WINDOW + 1, i, dtype=np.int32))
    window_array = np.concatenate(windows).astype(np.float32)  # (N, 2, 14)
    traj_id = np.concatenate(traj_ids)
    split = traj_split[traj_id]
    arrays = {
        "windows": window_array,
        "split": split.astype(np.uint8),
        "traj_id": traj_id.astype(np.int32),
        "q": q_all,
        "traj_offsets": offsets,
        "start_end_poses": np.stack([r[2] for r in results]).astype(np.float32),
    }
    lo, hi = desc.training_bounds()
    metadata = {
        "seed": int(seed),
        "robot": robot,
        "joint_names": list(desc.joint_names),
        "ranges_deg": [[round(math.degrees(a), 6), round(math.degrees(b), 6)] for a, b in zip(lo, hi, strict=True)],
        "rate_hz": float(rate_hz),
        "window": WINDOW,
        "velocity_limits": list(desc.velocity_limits),
        "acceleration_limits": list(desc.acceleration_limits),
        "counts": {
            "trajectories": n,
            "samples": int(len(q_all)),
            "windows": {name: int(np.sum(split == code)) for code, name in enumerate(SPLITS)},
            "trajectories_per_split": {name: int(np.sum(traj_split == code)) for code, name in enumerate(SPLITS)},
            "pose_attempts": int(sum(r[3] for r in results)),
        },
        "trajectory_split": traj_split.tolist(),
        "generator_version": GENERATOR_VERSION,
        "planner": "straight joint-space line, trapezoidal path timing, clamped cubic spline resampling",
    }
    return arrays, metadata


def save_robot_dataset(arrays: dict[str, np.ndarray], metadata: dict[str, Any], path: Path | None = None) -> str:
    """Write atomically (replacing an older file); returns the content hash."""
    return save_dataset(Path(path) if path else default_path(), arrays, metadata, fmt=FORMAT, version=VERSION)


def load_robot_dataset(path: Path | str | None = None) -> RobotDataset:
    """The dataset at `path` (default: data/robot_trajectories.safetensors); `DatasetError` if missing,
    foreign, of another version, corrupt, or lacking an array."""
    path = Path(path) if path else default_path()
    arrays, metadata, digest = load_dataset(path, fmt=FORMAT, version=VERSION)
    missing = [name for name in ARRAY_NAMES if name not in arrays]
    if missing:
        raise DatasetError(f"{path} lacks the arrays {', '.join(missing)}")
    ds = RobotDataset(**{name: arrays[name] for name in ARRAY_NAMES}, metadata=metadata, content_hash=digest,
                      path=path)
    if ds.windows.ndim != 3 or ds.windows.shape[1:] != (WINDOW, 14):
        raise DatasetError(f"{path}: windows have shape {ds.windows.shape}, expected (N, {WINDOW}, 14)")
    if not (len(ds.split) == len(ds.traj_id) == len(ds.windows)):
        raise DatasetError(f"{path}: windows, split and traj_id differ in length")
    if ds.traj_offsets[-1] != len(ds.q):
        raise DatasetError(f"{path}: traj_offsets end at {ds.traj_offsets[-1]}, q has {len(ds.q)} rows")
    return ds


def cli_main(args: argparse.Namespace) -> int:
    """`embody dataset robot`: generate, save, print the counts, the hash and the time taken."""
    start = time.perf_counter()
    arrays, metadata = generate_robot_dataset(n=args.trajectories, seed=args.seed, robot=args.robot,
                                              rate_hz=args.rate, workers=args.workers, progress=True)
    out = Path(args.out) if args.out else default_path()
    digest = save_robot_dataset(arrays, metadata, out)
    seconds = time.perf_counter() - start
    counts = metadata["counts"]
    w = counts["windows"]
    t = counts["trajectories_per_split"]
    print(f"wrote {out}")
    print(f"  {counts['trajectories']} trajectories ({t['train']} train / {t['val']} val / {t['test']} test), "
          f"{counts['samples']} samples at {metadata['rate_hz']:g} Hz")
    print(f"  windows [2, 14]: {w['train']} train / {w['val']} val / {w['test']} test")
    print(f"  content hash {digest}")
    print(f"  {seconds:.1f} s")
    return 0
