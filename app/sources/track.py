"""A motion track: what every file reader returns and what replay streams.

One shape for every format (MCAP recordings, CSV, MVNX, BVH), so replay, tests and benchmarks never care where a
track came from: `t` in seconds from the file's own timestamps (not re-derived from a nominal rate, so a file's
dropped or uneven frames replay as they were recorded), and `angles` in the 12-angle contract of
app.operator.angles (degrees, `ANGLE_NAMES` order).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.core.errors import FormatError
from app.operator.angles import ANGLE_NAMES, N_ANGLES, out_of_range


@dataclass(frozen=True)
class MotionTrack:
    """A sequence of operator arm samples read from a file."""

    t: np.ndarray  # (N,) s, non-decreasing, from the file's own timestamps
    angles: np.ndarray  # (N, 12) deg, app.operator.angles.ANGLE_NAMES order
    rate_hz: float  # the file's nominal rate (its header's, or 1 / median step)
    source: str  # human-readable description: format, path, what was read
    notes: tuple[str, ...] = field(default=())  # warnings worth showing the user (e.g. frames out of range)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float).reshape(-1)
        a = np.asarray(self.angles, dtype=float)
        if a.ndim != 2 or a.shape[1] != N_ANGLES:
            raise FormatError(f"{self.source}: angles must be (N, {N_ANGLES}), got {a.shape}")
        if a.shape[0] != t.shape[0]:
            raise FormatError(f"{self.source}: {t.shape[0]} timestamps for {a.shape[0]} frames")
        if t.shape[0] == 0:
            raise FormatError(f"{self.source}: no frames")
        steps = np.diff(t)
        if np.any(~np.isfinite(t)):
            raise FormatError(f"{self.source}: frame {int(np.flatnonzero(~np.isfinite(t))[0])} has no finite time")
        if np.any(steps < 0):
            i = int(np.flatnonzero(steps < 0)[0]) + 1
            raise FormatError(f"{self.source}: time goes backwards at frame {i} ({t[i - 1]:.6f} -> {t[i]:.6f} s)")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise FormatError(f"{self.source}: rate must be positive, got {self.rate_hz}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "angles", a)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.t[-1] - self.t[0])

    def from_time(self, start_s: float) -> MotionTrack:
        """The part of the track from `start_s` seconds after its first sample (replay's --start)."""
        if start_s <= 0:
            return self
        keep = self.t >= self.t[0] + start_s - 1e-9
        if not keep.any():
            raise FormatError(f"{self.source}: --start {start_s:g} s is past the end ({self.duration:.3f} s)")
        return MotionTrack(self.t[keep], self.angles[keep], self.rate_hz, self.source, self.notes)

    def implausible_frames(self) -> list[tuple[int, list[str]]]:
        """(frame index, what is out of range) for every frame the service would refuse."""
        return [(i, bad) for i in range(len(self)) if (bad := out_of_range(self.angles[i]))]

    def as_dict_rows(self) -> list[dict[str, float]]:
        """Rows keyed by angle name (for CSV export and debugging)."""
        return [{"t": float(ti), **dict(zip(ANGLE_NAMES, map(float, row), strict=True))}
                for ti, row in zip(self.t, self.angles, strict=True)]


def nominal_rate(t: np.ndarray) -> float:
    """1 / median step of the timestamps: robust to a few dropped frames; 0 with fewer than two samples."""
    steps = np.diff(np.asarray(t, dtype=float))
    steps = steps[steps > 0]
    return float(1.0 / np.median(steps)) if steps.size else 0.0
