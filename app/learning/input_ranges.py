"""The operator-angle ranges a mapping was trained on, and what inference does outside them.

A mapper only knows the operator angles its demonstrations showed. Beyond them its output is an extrapolation of
a small network, which in practice turns the robot's wrist (J5 against J7) while the tool barely moves. So both
pipelines (`app.learning.fast_inference`) clamp each of the 12 angles into its range before the mapper: past
the edge the command saturates (constant, so monotonic, and no null-space spin beyond the edge), and the target
message says which angles were clamped and by how much (`out_of_range`, docs/api.md, `/ws/robot`).

The ranges are per angle (a box), in degrees, in `ANGLE_NAMES` order:

* **trained**: the smallest and largest value of each angle over the training pairs (`from_angles`), stored in
  the bundle's metadata as `input_ranges` = {"source": ..., "deg": {angle name: [low, high]}};
* **comfortable** (a bundle without them): the image of the robot's training ranges under the operator model's
  nominal correspondence (docs/operator_model.md), widened by `COMFORTABLE_MARGIN_DEG` for a person's own
  offsets and sensor noise, which the nominal correspondence does not have.

`excess(angles)` is the signed amount beyond the range (positive above the high end, negative below the low
end, 0 inside); `out_of_range` is the same as {name: degrees} for the clamped angles only.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from app.operator.angles import ANGLE_NAMES, N_ANGLES
from app.operator.model import NOMINAL, robot_to_human
from app.robots import gen3

METADATA_KEY: Final = "input_ranges"

#: Added on both sides of the comfortable ranges (deg): the nominal correspondence has no offsets or noise, a
#: person's data do (profile 1's offsets reach 3 deg, its noise and tremor about 1 deg).
COMFORTABLE_MARGIN_DEG: Final = 5.0

#: Decimal places of the degrees in an `out_of_range` flag.
FLAG_DECIMALS: Final = 2


class InputRangeError(ValueError):
    """Ranges metadata that do not describe 12 finite (low < high) intervals named by the angle contract."""


@dataclass(frozen=True)
class InputRanges:
    """Per-angle (low, high) in degrees, (12,) each, and where they come from."""

    low: np.ndarray
    high: np.ndarray
    source: str

    def __post_init__(self) -> None:
        lo = np.asarray(self.low, dtype=np.float64)
        hi = np.asarray(self.high, dtype=np.float64)
        if lo.shape != (N_ANGLES,) or hi.shape != (N_ANGLES,):
            raise InputRangeError(f"input ranges need {N_ANGLES} lows and highs, got {lo.shape} and {hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(lo >= hi):
            bad = [ANGLE_NAMES[i] for i in range(N_ANGLES) if not (np.isfinite(lo[i]) and np.isfinite(hi[i])
                                                                   and lo[i] < hi[i])]
            raise InputRangeError(f"input ranges must be finite with low < high; not so for {', '.join(bad)}")
        object.__setattr__(self, "low", np.ascontiguousarray(lo))
        object.__setattr__(self, "high", np.ascontiguousarray(hi))

    def clamp(self, angles_deg: np.ndarray) -> np.ndarray:
        """(..., 12) degrees clamped into the ranges (a new array)."""
        return np.clip(np.asarray(angles_deg, dtype=np.float64), self.low, self.high)

    def excess(self, angles_deg: np.ndarray) -> np.ndarray:
        """(..., 12) signed degrees beyond the ranges: > 0 above the high end, < 0 below the low end, 0 inside."""
        a = np.asarray(angles_deg, dtype=np.float64)
        return a - self.clamp(a)

    def out_of_range(self, angles_deg: np.ndarray) -> dict[str, float]:
        """{angle name: signed degrees beyond its range} for one frame's angles outside; {} when all are inside."""
        return flag(self.excess(np.asarray(angles_deg, dtype=np.float64).reshape(N_ANGLES)))

    def union(self, other: InputRanges, source: str | None = None) -> InputRanges:
        return InputRanges(np.minimum(self.low, other.low), np.maximum(self.high, other.high),
                           source or f"{self.source} + {other.source}")

    def to_metadata(self) -> dict[str, Any]:
        return {"source": self.source,
                "deg": {name: [round(float(lo), 4), round(float(hi), 4)]
                        for name, lo, hi in zip(ANGLE_NAMES, self.low, self.high, strict=True)}}

    @classmethod
    def from_metadata(cls, d: Any) -> InputRanges:
        if not isinstance(d, dict) or not isinstance(d.get("deg"), dict):
            raise InputRangeError('input_ranges must be an object {"source": str, "deg": {angle: [low, high]}}')
        deg = d["deg"]
        if sorted(deg) != sorted(ANGLE_NAMES):
            missing = sorted(set(ANGLE_NAMES) - set(deg))
            extra = sorted(set(deg) - set(ANGLE_NAMES))
            raise InputRangeError(f"input_ranges names differ from the angle contract: missing {missing}, "
                                  f"unknown {extra}")
        try:
            pairs = [(float(deg[n][0]), float(deg[n][1])) for n in ANGLE_NAMES
                     if isinstance(deg[n], list) and len(deg[n]) == 2]
        except (TypeError, ValueError):
            raise InputRangeError("input_ranges values must be [low, high] numbers") from None
        if len(pairs) != N_ANGLES:
            raise InputRangeError("input_ranges values must be [low, high] pairs")
        return cls(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]), str(d.get("source", "")))


def flag(excess_deg: np.ndarray) -> dict[str, float]:
    """{angle name: rounded signed degrees} of the non-zero entries of a (12,) excess."""
    return {ANGLE_NAMES[i]: round(float(e), FLAG_DECIMALS) for i, e in enumerate(excess_deg) if e != 0.0}


def from_angles(angles_deg: np.ndarray, source: str = "training pairs") -> InputRanges:
    """The smallest and largest value of each angle over (N, 12) degrees (the training pairs)."""
    a = np.asarray(angles_deg, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != N_ANGLES or len(a) == 0:
        raise InputRangeError(f"expected (N, {N_ANGLES}) operator angles, got shape {a.shape}")
    return InputRanges(a.min(0), a.max(0), source)


def comfortable(margin_deg: float = COMFORTABLE_MARGIN_DEG) -> InputRanges:
    """The nominal correspondence's image of the robot's training ranges, widened by `margin_deg`.

    Each human angle is linear in the robot joints except the wrist's polar pair (J6, J7), so the extremes lie
    on a grid with the range ends of J1..J5 and a fine sweep of J6 and J7."""
    ends = [np.array(r) for r in gen3.TRAINING_RANGES_DEG[:5]]
    fine = [np.linspace(lo, hi, 61) for lo, hi in gen3.TRAINING_RANGES_DEG[5:]]
    grid = np.array(list(itertools.product(*ends, *fine)), dtype=np.float64)
    h = robot_to_human(np.deg2rad(grid), NOMINAL)
    return InputRanges(h.min(0) - margin_deg, h.max(0) + margin_deg,
                       f"operator model's comfortable ranges +- {margin_deg:g} deg")


def of_metadata(metadata: dict[str, Any]) -> InputRanges:
    """A bundle's stored ranges, or the comfortable ones when it has none."""
    stored = metadata.get(METADATA_KEY)
    return comfortable() if stored is None else InputRanges.from_metadata(stored)
