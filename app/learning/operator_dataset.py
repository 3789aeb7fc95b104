"""The paired operator dataset: (operator arm angles, robot window, latent) at 40 Hz, as in the paper.

The paper's pairs came from one person in an Xsens suit mimicking a real Gen3. Here (see docs/operator_model.md):

1. each of the 86 actions (app.operator.actions) is played on the simulated arm (`SimGen3(realtime=False)`,
   250 Hz): the planned motion is sent as targets, the arm's measured joint angles are recorded;
2. an operator profile mimics the recording at its own sensor rate (60 Hz with jitter and dropped frames for
   most profiles), with its reaction lag, response, tremor and noise (app.operator.profiles);
3. the person's delay behind the robot is estimated from the recordings alone - the cross-correlation of the
   robot's joint speed with the person's angular speed, summed over all actions (no knowledge of the mapping
   or of the profile is used) - and compensated when pairing;
4. robot and human recordings are aligned with cubic splines on a 40 Hz grid of robot time t: human angles at
   t + lag, robot window [q(t), q(t + 0.1 s)] as (cos, sin) features, the paper's [2, 14] VAE input;
5. the windows are encoded to latent means by a trained VAE encoder (the mapper's regression targets). Without a
   VAE the latent is left NaN, to be filled later with `fill_latent`.

Whole actions are held out for validation and test (80 / 10 / 10, seeded, single- and multi-joint actions
split separately) so no test frame shares a motion with a training frame.

    embody dataset operator                        # profile 1, VAE of models/default.safetensors
    embody dataset operator --profile 3 --vae models/vae.safetensors
    embody dataset operator --bundle none          # pairs only, latent NaN
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from app.core.errors import DatasetError
from app.core.paths import data_dir, models_dir
from app.learning.bundle import load_bundle
from app.learning.dataset_io import load_dataset, save_dataset
from app.learning.features import robot_features
from app.learning.vae import encode_means
from app.operator.actions import ACTION_SETS, ACTIONS, DEFAULT_ACTION_SET, Action, action_trajectory, is_extra
from app.operator.angles import ANGLE_NAMES, PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG
from app.operator.profiles import get_profile
from app.robots.sim import SimGen3

FORMAT = "embody-operator-dataset"
VERSION = 1
#: Bumped whenever the generation changes in a way that changes the arrays for the same seed; a file built by
#: another generator is refused on load (its actions differ from app.operator.actions.ACTIONS).
#: 2: the actions never rest at the straight wrist.
GENERATOR_VERSION = 2
SPLITS = ("train", "val", "test")  # split codes 0, 1, 2
SPLIT_FRACTIONS = (0.8, 0.1, 0.1)
PAIR_RATE_HZ = 40.0  # the paper's pairing rate (0.025 s)
WINDOW_DT_S = 0.1  # the VAE window's second step, 100 ms after the first
CONTROL_RATE_HZ = 250.0  # the simulated arm's control rate
LATENT_SIZE = 10  # the width of the NaN latent of a dataset built without a VAE
#: Lag search for the cross-correlation: candidates 0..MAX_LAG_S on a LAG_RATE_HZ grid, refined parabolically.
MAX_LAG_S = 1.5
LAG_RATE_HZ = 100.0
#: Gaussian smoothing (s, std) of the human angles before differentiating them (the sensor noise).
SPEED_SMOOTHING_S = 0.04
ARRAY_NAMES = ("angles", "windows", "latent", "q", "action_id", "split", "t")


def default_path(profile: int) -> Path:
    return data_dir() / f"operator_profile{int(profile)}.safetensors"


@dataclass
class OperatorDataset:
    """Operator pairs: one row per 40 Hz robot time of one action."""

    angles: np.ndarray  # (N, 12) float32 deg, app.operator.angles order, at t + lag
    windows: np.ndarray  # (N, 2, 14) float32, robot [cos q..., sin q...] at t and t + 0.1 s
    latent: np.ndarray  # (N, 10) float32, the VAE encoder's mean of each window (NaN until encoded)
    q: np.ndarray  # (N, 7) float32 rad, the robot at t
    action_id: np.ndarray  # (N,) int16, index into app.operator.actions.ACTIONS
    split: np.ndarray  # (N,) uint8, 0 train, 1 val, 2 test (whole actions)
    t: np.ndarray  # (N,) float32 s, robot time within the action
    metadata: dict[str, Any] = field(default_factory=dict)
    content_hash: str = ""
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.angles)

    @property
    def has_latent(self) -> bool:
        return bool(np.all(np.isfinite(self.latent)))

    def mask(self, split: str) -> np.ndarray:
        """(N,) bool of the rows in one split ("train", "val" or "test")."""
        try:
            code = SPLITS.index(split)
        except ValueError:
            raise ValueError(f"unknown split {split!r}; splits: {', '.join(SPLITS)}") from None
        return self.split == code

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ARRAY_NAMES}


# -- recording ---------------------------------------------------------------------------------------------------
def record_action(action: Action, control_rate_hz: float = CONTROL_RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Play one action on a `SimGen3(realtime=False)`: `(t (M,), q (M, 7))`, the arm's measured joint angles."""
    t_plan, q_plan = action_trajectory(action, control_rate_hz)
    sim = SimGen3(control_rate_hz=control_rate_hz, initial_q=q_plan[0], realtime=False)
    sim.connect()
    try:
        times = [sim.read_state().t]
        qs = [sim.read_state().q]
        for target in q_plan[1:]:
            sim.send_target(target)
            state = sim.step(1)
            times.append(state.t)
            qs.append(state.q)
    finally:
        sim.disconnect()
    return np.asarray(times, dtype=float), np.asarray(qs, dtype=float)


# -- lag ---------------------------------------------------------------------------------------------------------
def _speed(t: np.ndarray, x: np.ndarray, grid: np.ndarray, smooth_s: float) -> np.ndarray:
    """Norm of the time derivative of `x` (a spline through the samples, Gaussian-smoothed) on `grid`.

    Outside the samples the signal holds its first or last value (speed zero): a spline extrapolated past its
    data invents motion, and a recording that starts late (an operator who connects after the robot moved)
    would pull the lag estimate toward whatever that invented motion matches.
    """
    on_grid = CubicSpline(t, x, axis=0)(np.clip(grid, t[0], t[-1]))
    if smooth_s > 0:
        on_grid = gaussian_filter1d(on_grid, smooth_s * LAG_RATE_HZ, axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(on_grid, 1.0 / LAG_RATE_HZ, axis=0), axis=1)


def estimate_lag(robot: list[tuple[np.ndarray, np.ndarray]], human: list[tuple[np.ndarray, np.ndarray]],
                 max_lag_s: float = MAX_LAG_S) -> float:
    """How long (s) the person's motion trails the robot's, from the recordings only.

    For every action: the robot's joint speed |dq/dt| and the person's angular speed |da/dt| (both norms over
    all joints, so the estimate needs no knowledge of the mapping), zero-mean, cross-correlated over lags
    0..max_lag_s; the correlations of all actions are summed and the peak refined by a parabola through its
    neighbours. The result is the reaction lag plus the delay of the person's smooth response.
    """
    n_lags = int(round(max_lag_s * LAG_RATE_HZ)) + 1
    total = np.zeros(n_lags)
    for (t_r, q_r), (t_h, a_h) in zip(robot, human, strict=True):
        grid = np.arange(t_r[0], t_r[-1], 1.0 / LAG_RATE_HZ)
        r = _speed(t_r, np.rad2deg(q_r), grid, 0.0)
        grid_h = np.arange(t_r[0], t_h[-1], 1.0 / LAG_RATE_HZ)
        h = _speed(t_h, a_h, grid_h, SPEED_SMOOTHING_S)
        r = r - r.mean()
        h = h - h.mean()
        scale = np.linalg.norm(r) * np.linalg.norm(h)
        if scale == 0.0:
            continue
        for k in range(n_lags):  # correlation of r(t) with h(t + k / rate)
            m = min(len(r), len(h) - k)
            if m > 0:
                total[k] += float(r[:m] @ h[k:k + m]) / scale
    k = int(np.argmax(total))
    if 0 < k < n_lags - 1:
        y0, y1, y2 = total[k - 1:k + 2]
        denom = y0 - 2.0 * y1 + y2
        offset = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
    else:
        offset = 0.0
    return (k + offset) / LAG_RATE_HZ


# -- pairing -----------------------------------------------------------------------------------------------------
def pair_action(t_r: np.ndarray, q_r: np.ndarray, t_h: np.ndarray, a_h: np.ndarray,
                lag_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`(t (K,), angles (K, 12), q (K, 7), q_next (K, 7))` on the 40 Hz grid of robot time.

    Cubic splines through each recording; the human is read `lag_s` later than the robot. Only times where
    both the window's second step and the lagged human sample lie inside their recordings are kept.
    """
    last = min(t_r[-1] - WINDOW_DT_S, t_h[-1] - lag_s)
    t = t_r[0] + np.arange(0.0, last - t_r[0] + 1e-9, 1.0 / PAIR_RATE_HZ)
    t = t[t + lag_s >= t_h[0]]  # the person's recording may start after the robot's (a late connection)
    robot = CubicSpline(t_r, q_r, axis=0)
    angles = CubicSpline(t_h, a_h, axis=0)(t + lag_s)
    angles = np.clip(angles, PLAUSIBLE_LOW_DEG, PLAUSIBLE_HIGH_DEG)  # a spline may overshoot by a hair
    return t, angles, robot(t), robot(t + WINDOW_DT_S)


def split_actions(seed: int) -> np.ndarray:
    """(86,) uint8 split code per action: single- and multi-joint actions each cut 80 / 10 / 10, seeded."""
    rng = np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(2**31,)))
    codes = np.zeros(len(ACTIONS), dtype=np.uint8)
    for kind in ("single", "multi"):
        ids = np.array([a.id for a in ACTIONS if a.kind == kind])
        order = rng.permutation(ids)
        n_val = max(1, round(SPLIT_FRACTIONS[1] * len(ids)))
        n_test = max(1, round(SPLIT_FRACTIONS[2] * len(ids)))
        codes[order[:n_val]] = 1
        codes[order[n_val:n_val + n_test]] = 2
    return codes


# -- latent ------------------------------------------------------------------------------------------------------
def _resolve_vae(vae: Any) -> tuple[Any, dict[str, Any]]:
    """(GRUVAE, description for the metadata) from a GRUVAE or a ModelBundle."""
    import torch

    model = getattr(vae, "vae", vae)
    if not isinstance(model, torch.nn.Module) or not hasattr(model, "encode"):
        raise TypeError(f"expected a GRUVAE or a ModelBundle, got {type(vae).__name__}")
    h = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    info = {"weights_sha256": h.hexdigest(), "bundle_id": str(getattr(vae, "id", "")) if model is not vae else ""}
    return model, info


def fill_latent(ds: OperatorDataset, vae: Any) -> OperatorDataset:
    """The dataset with `latent` replaced by `vae`'s encoder means (a GRUVAE or a ModelBundle)."""
    model, info = _resolve_vae(vae)
    latent = encode_means(model, ds.windows).astype(np.float32)
    meta = dict(ds.metadata, vae=info, latent_size=int(latent.shape[1]))
    return replace(ds, latent=latent, metadata=meta, content_hash="", path=None)


# -- the whole set -----------------------------------------------------------------------------------------------
def build_operator_dataset(profile: int = 1, vae: Any = None, seed: int = 0, progress: bool = True,
                           actions: tuple[Action, ...] | None = None) -> OperatorDataset:
    """Play the actions, mimic them with `profile`, estimate the lag, pair at 40 Hz, encode (if `vae`).

    `actions` (default: the `DEFAULT_ACTION_SET` demonstrations, the 86 and the extra multi-joint ones) lets
    tests build a small set; the split is always the one of the 86, the extra demonstrations all train, and
    other actions (evaluation's novel configurations) are all test.
    """
    from tqdm import tqdm

    prof = get_profile(profile)
    chosen = ACTION_SETS[DEFAULT_ACTION_SET] if actions is None else tuple(actions)
    start = time.perf_counter()
    robot_recs, human_recs, true_lags = [], [], []
    for action in tqdm(chosen, desc=f"profile {profile}: actions", unit="action", disable=not progress,
                       file=sys.stderr):
        t_r, q_r = record_action(action)
        # Each action draws from its own child seed: a subset of actions gives the same recordings.
        rng = np.random.default_rng(np.random.SeedSequence(entropy=[int(seed), int(profile)], spawn_key=(action.id,)))
        t_h, a_h, lag = prof.mimic_with_lag(t_r, q_r, rng)
        robot_recs.append((t_r, q_r))
        human_recs.append((t_h, a_h))
        true_lags.append(lag + prof.response_s)
    lag_est = estimate_lag(robot_recs, human_recs)

    codes = split_actions(seed)
    parts: dict[str, list[np.ndarray]] = {name: [] for name in ("t", "angles", "q", "q_next", "action_id")}
    for action, (t_r, q_r), (t_h, a_h) in zip(chosen, robot_recs, human_recs, strict=True):
        t, angles, q, q_next = pair_action(t_r, q_r, t_h, a_h, lag_est)
        for name, value in (("t", t), ("angles", angles), ("q", q), ("q_next", q_next),
                            ("action_id", np.full(len(t), action.id))):
            parts[name].append(value)
    cat = {name: np.concatenate(values) for name, values in parts.items()}
    action_id = cat["action_id"].astype(np.int16)
    known = action_id < len(ACTIONS)  # actions outside the 86 (app.operator.actions.random_actions): test,
    # except the extra demonstrations (EXTRA_ACTIONS), which train
    split = np.where(known, codes[np.where(known, action_id, 0)], np.where(is_extra(action_id), 0, 2)
                     ).astype(np.uint8)
    windows = np.stack([robot_features(cat["q"]), robot_features(cat["q_next"])], axis=1).astype(np.float32)
    n = len(action_id)

    true_mean = float(np.mean(true_lags))
    metadata = {
        "profile": int(profile),
        "profile_description": prof.description,
        "seed": int(seed),
        "angle_names": list(ANGLE_NAMES),
        "actions": [a.name for a in ACTIONS],
        "actions_used": [a.id for a in chosen],
        "action_split": codes.tolist(),
        "pair_rate_hz": PAIR_RATE_HZ,
        "window_dt_s": WINDOW_DT_S,
        "control_rate_hz": CONTROL_RATE_HZ,
        "sensor_rate_hz": prof.rate_hz,
        "lag": {"estimated_s": round(float(lag_est), 4), "true_mean_s": round(true_mean, 4),
                "error_s": round(float(lag_est) - true_mean, 4), "reaction_lag_s": prof.lag_s,
                "response_s": prof.response_s,
                "method": "cross-correlation of robot joint speed and operator angular speed, all actions summed"},
        "counts": {"pairs": n, "actions": len(chosen),
                   "pairs_per_split": {s: int(np.sum(split == c)) for c, s in enumerate(SPLITS)},
                   "actions_per_split": {s: len(np.unique(action_id[split == c])) for c, s in enumerate(SPLITS)}},
        "vae": None,
        "latent_size": LATENT_SIZE,
        "generator_version": GENERATOR_VERSION,
    }
    ds = OperatorDataset(
        angles=cat["angles"].astype(np.float32), windows=windows,
        latent=np.full((n, LATENT_SIZE), np.nan, dtype=np.float32), q=cat["q"].astype(np.float32),
        action_id=action_id, split=split, t=cat["t"].astype(np.float32), metadata=metadata,
    )
    if vae is not None:
        ds = fill_latent(ds, vae)
    ds.metadata["build_seconds"] = round(time.perf_counter() - start, 2)
    return ds


# -- files -------------------------------------------------------------------------------------------------------
def save_operator_dataset(ds: OperatorDataset, path: Path | str | None = None) -> str:
    """Write atomically (replacing an older file); returns the content hash."""
    out = Path(path) if path else default_path(ds.metadata.get("profile", 1))
    ds.metadata.setdefault("generator_version", GENERATOR_VERSION)
    digest = save_dataset(out, ds.arrays(), ds.metadata, fmt=FORMAT, version=VERSION)
    ds.content_hash, ds.path = digest, out
    return digest


def load_operator_dataset(path: Path | str | None = None) -> OperatorDataset:
    """The dataset at `path` (default: profile 1's); `DatasetError` if missing, foreign, old, corrupt or
    inconsistent (an array missing or of the wrong shape)."""
    path = Path(path) if path else default_path(1)
    arrays, metadata, digest = load_dataset(path, fmt=FORMAT, version=VERSION)
    missing = [name for name in ARRAY_NAMES if name not in arrays]
    if missing:
        raise DatasetError(f"{path} lacks the arrays {', '.join(missing)}")
    built_by = metadata.get("generator_version", GENERATOR_VERSION)  # pairs made by hand carry none
    if built_by != GENERATOR_VERSION:
        raise DatasetError(f"{path} was built by operator-dataset generator {built_by}, this code is generator "
                           f"{GENERATOR_VERSION} (the actions changed); regenerate it with `embody dataset operator "
                           f"--profile {metadata.get('profile', 1)}`")
    ds = OperatorDataset(**{name: arrays[name] for name in ARRAY_NAMES}, metadata=metadata, content_hash=digest,
                         path=path)
    n = len(ds.angles)
    expected = {"angles": (n, 12), "windows": (n, 2, 14), "q": (n, 7), "action_id": (n,), "split": (n,), "t": (n,)}
    for name, shape in expected.items():
        if getattr(ds, name).shape != shape:
            raise DatasetError(f"{path}: {name} has shape {getattr(ds, name).shape}, expected {shape}")
    if ds.latent.ndim != 2 or len(ds.latent) != n:
        raise DatasetError(f"{path}: latent has shape {ds.latent.shape}, expected ({n}, latent)")
    return ds


def _vae_from_args(args: argparse.Namespace) -> tuple[Any, str]:
    """(ModelBundle or None, what was used) from --vae / --bundle (`--bundle none`: no VAE)."""
    if getattr(args, "vae", None):
        return load_bundle(args.vae), str(args.vae)
    bundle = getattr(args, "bundle", None)
    if bundle and bundle.lower() == "none":
        return None, "none"
    path = Path(bundle) if bundle else models_dir() / "default.safetensors"
    if bundle or path.is_file():
        return load_bundle(path), str(path)
    return None, f"none ({path} does not exist)"


def cli_main(args: argparse.Namespace) -> int:
    """`embody dataset operator`: build, save, print the counts, the lag estimate, the hash and the time."""
    start = time.perf_counter()
    vae, source = _vae_from_args(args)
    ds = build_operator_dataset(profile=args.profile, vae=vae, seed=args.seed, progress=True,
                                actions=ACTION_SETS[getattr(args, "actions", None) or DEFAULT_ACTION_SET])
    out = Path(args.out) if args.out else default_path(args.profile)
    digest = save_operator_dataset(ds, out)
    meta = ds.metadata
    c = meta["counts"]
    lag = meta["lag"]
    print(f"wrote {out}")
    print(f"  profile {meta['profile']}: {c['pairs']} pairs from {c['actions']} actions "
          f"({'/'.join(str(v) for v in c['actions_per_split'].values())} actions, "
          f"{'/'.join(str(v) for v in c['pairs_per_split'].values())} pairs train/val/test)")
    print(f"  lag: estimated {lag['estimated_s']:.3f} s, true mean {lag['true_mean_s']:.3f} s "
          f"(error {1000 * lag['error_s']:+.0f} ms)")
    print(f"  latent: {'VAE of ' + source if vae is not None else 'not encoded (' + source + '); NaN'}")
    print(f"  content hash {digest}")
    print(f"  {time.perf_counter() - start:.1f} s")
    return 0
