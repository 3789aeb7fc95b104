"""Small synthetic robot windows and operator pairs for the learning tests (no generated files needed)."""

from __future__ import annotations

import numpy as np

from app.learning.features import robot_features

# Gen3 training ranges (deg), as in app/robots/gen3.py TRAINING_RANGES_DEG
_LO = np.deg2rad([-15.0, 60.0, -15.0, -120.0, -90.0, -90.0, -90.0])
_HI = np.deg2rad([90.0, 120.0, 90.0, -60.0, 180.0, 30.0, 0.0])


def robot_windows(n: int, seed: int = 0, test_fraction: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(windows (n, 2, 14) float32, split (n,) uint8, q (n, 2, 7)): configurations inside the training ranges,
    the second step up to 5 deg further along a random direction (the 10 Hz step of a 50 deg/s motion)."""
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(_LO, _HI, size=(n, 7))
    q1 = np.clip(q0 + rng.uniform(-1, 1, size=(n, 7)) * np.deg2rad(5.0), _LO, _HI)
    q = np.stack([q0, q1], axis=1)
    split = np.zeros(n, np.uint8)
    k = max(1, int(n * test_fraction))
    split[-2 * k:-k] = 1
    split[-k:] = 2
    return robot_features(q).astype(np.float32), split, q


def operator_pairs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Pairs from a fixed, smooth stand-in operator model: 7 of the 12 angles follow the robot joints."""
    windows, split, q = robot_windows(n, seed)
    rng = np.random.default_rng(seed + 1)
    deg = np.rad2deg(q[:, 0])
    angles = rng.normal(0.0, 1.0, size=(n, 12))
    angles[:, 3] += deg[:, 1] - 90.0  # shoulder abduction ~ J2
    angles[:, 5] += deg[:, 0]  # shoulder flexion ~ J1
    angles[:, 4] += deg[:, 2]  # upper-arm rotation ~ J3
    angles[:, 8] += -deg[:, 3] - 30.0  # elbow flexion ~ J4
    angles[:, 7] += deg[:, 4] * 0.5  # forearm rotation ~ J5
    angles[:, 11] += deg[:, 5] * 0.8  # wrist flexion ~ J6
    angles[:, 9] += deg[:, 6] * 0.5  # wrist deviation ~ J7
    return {"angles": angles.astype(np.float32), "windows": windows, "split": split}
