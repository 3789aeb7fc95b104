"""Angle <-> network feature encodings, defined once.

Angles enter the networks as projected unit values (cos, sin) so that a jump from -180 to 179 degrees is no
discontinuity (the paper's Data Collection section). Layout: all cosines first, then all sines, so a
vector of n angles becomes 2n features `[cos a_1 .. cos a_n, sin a_1 .. sin a_n]`.
"""

from __future__ import annotations

import numpy as np


def angles_to_unit(angles_rad: np.ndarray) -> np.ndarray:
    """(..., n) radians -> (..., 2n) `[cos..., sin...]`."""
    a = np.asarray(angles_rad)
    return np.concatenate([np.cos(a), np.sin(a)], axis=-1)


def unit_to_angles(features: np.ndarray) -> np.ndarray:
    """(..., 2n) `[cos..., sin...]` -> (..., n) radians in (-pi, pi], via atan2 (no need to be unit length)."""
    f = np.asarray(features)
    n = f.shape[-1] // 2
    return np.arctan2(f[..., n:], f[..., :n])


def human_features(angles_deg: np.ndarray) -> np.ndarray:
    """(..., 12) operator angles in degrees -> (..., 24) mapper input."""
    return angles_to_unit(np.deg2rad(angles_deg))


def robot_features(q_rad: np.ndarray) -> np.ndarray:
    """(..., 7) joint angles in radians -> (..., 14) VAE features."""
    return angles_to_unit(q_rad)


def wrap_to_reference(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Shift each angle of `q` by a multiple of 2 pi to lie within pi of `reference` (unbounded joints)."""
    q = np.asarray(q, dtype=float)
    return reference + (q - reference + np.pi) % (2 * np.pi) - np.pi
