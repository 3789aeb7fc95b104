"""Operator profiles: four simulated people mimicking the robot, differing the way the paper's participants did.

A profile is a `Correspondence` (gains, offsets, how much the shoulder girdle and the trunk take part; see
app.operator.model) plus the person's dynamics and the sensor: a reaction lag, a smooth following response,
small per-action amplitude errors, tremor, sensor noise, an arm's range limits, and a sampling clock (60 Hz like
the Xsens Awinda, with timestamp jitter and the odd dropped frame). `profile.mimic(t_robot, q_robot, rng)` turns
a robot recording into that person's recording at their own rate.

Profile 1 is the participant whose data trains the default model. Profile 3 is the paper's participant 3, who
"attempted to use a lower back bending motion to control" J1: much of J1's swing goes to the trunk (invisible
in the 12 angles) and to the shoulder girdle. The figures are plausible choices, not measurements of anyone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from scipy.signal import lfilter

from app.core.errors import UnknownProfileError
from app.operator.angles import ANGLE_NAMES, N_ANGLES, PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG
from app.operator.model import NEUTRAL_ROBOT_DEG, Correspondence, robot_to_human

#: Internal rate (Hz) at which the person's motion is simulated before it is sampled at the sensor's rate.
SIM_RATE_HZ: Final = 500.0

#: Tremor reaches the distal segments most: relative amplitude at T4-shoulder, shoulder, elbow, wrist.
_TREMOR_WEIGHTS: Final = np.repeat([0.2, 0.4, 0.7, 1.0], 3)

#: A human arm's range (deg, app.operator.angles order) that a profile's motion saturates softly towards.
ARM_RANGE_DEG: Final[tuple[tuple[float, float], ...]] = (
    (-30.0, 40.0), (-30.0, 30.0), (-20.0, 40.0),  # T4-shoulder (girdle)
    (-40.0, 130.0), (-60.0, 90.0), (-30.0, 170.0),  # shoulder: abduction, rotation (+ internal), flexion
    (-10.0, 30.0), (-100.0, 100.0), (-5.0, 150.0),  # elbow: carrying angle, pronation, flexion
    (-30.0, 45.0), (-30.0, 30.0), (-80.0, 85.0),  # wrist: ulnar deviation, pronation share, flexion
)


@dataclass(frozen=True)
class OperatorProfile:
    """One simulated person. Times in seconds, angles in degrees."""

    number: int
    description: str
    correspondence: Correspondence
    lag_s: float  # reaction lag behind the robot
    lag_jitter_s: float  # per-recording variation of the lag (std)
    response_s: float  # smoothness of the following motion: two first-order stages of response_s / 2 each
    amplitude_jitter: float  # per-recording relative error of how far the person moves (std, per angle)
    noise_deg: float  # white sensor noise (std)
    tremor_deg: float  # tremor amplitude at the wrist (the shoulder sees less)
    tremor_hz: float  # tremor frequency (a few Hz; each angle a little different)
    rate_hz: float = 60.0  # the sensor's sample rate
    jitter_s: float = 0.002  # timestamp jitter (uniform +-)
    drop_rate: float = 0.005  # fraction of frames lost
    range_deg: tuple[tuple[float, float], ...] = ARM_RANGE_DEG  # the arm's limits

    def __post_init__(self) -> None:
        lo, hi = self.range_low, self.range_high
        if len(self.range_deg) != N_ANGLES or np.any(lo >= hi):
            raise ValueError(f"profile {self.number}: range_deg must be 12 (low, high) pairs with low < high")
        bad = [ANGLE_NAMES[i] for i in np.flatnonzero((lo < PLAUSIBLE_LOW_DEG) | (hi > PLAUSIBLE_HIGH_DEG))]
        if bad:
            raise ValueError(f"profile {self.number}: range_deg outside the plausible ranges for {', '.join(bad)}")
        if not 0.0 < self.jitter_s < 0.5 / self.rate_hz:
            raise ValueError(f"profile {self.number}: jitter_s must be positive and under half a sample period")

    @property
    def range_low(self) -> np.ndarray:
        return np.array([r[0] for r in self.range_deg])

    @property
    def range_high(self) -> np.ndarray:
        return np.array([r[1] for r in self.range_deg])

    @property
    def effective_delay_s(self) -> float:
        """How far the person's angles trail the robot on average: the reaction lag plus the response's delay."""
        return self.lag_s + self.response_s

    def pose(self, q_rad: np.ndarray) -> np.ndarray:
        """(..., 7) -> (..., 12): the angles this person holds for a robot configuration (no noise, no lag)."""
        return self.saturate(robot_to_human(q_rad, self.correspondence))

    def saturate(self, angles_deg: np.ndarray) -> np.ndarray:
        """Soft range limits: identity well inside the arm's range, approaching (never passing) its ends."""
        lo, hi = self.range_low, self.range_high
        knee = 0.1 * (hi - lo)
        a = np.asarray(angles_deg, dtype=float)
        upper, lower = hi - knee, lo + knee
        a = np.where(a > upper, upper + knee * np.tanh((a - upper) / knee), a)
        return np.where(a < lower, lower - knee * np.tanh((lower - a) / knee), a)

    def mimic(self, t_robot: np.ndarray, q_robot: np.ndarray,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The person's recording of mimicking a robot recording: `(t_human (M,), angles_deg (M, 12))`.

        `t_robot` (N,) increasing seconds and `q_robot` (N, 7) radians. The recording starts with the robot's
        and runs on past its end by the lag and the settling of the response, at `rate_hz` with jitter and
        dropped frames; every angle lies within the profile's range (so within the plausible ranges).
        """
        t_h, angles, _ = self.mimic_with_lag(t_robot, q_robot, rng)
        return t_h, angles

    def mimic_with_lag(self, t_robot: np.ndarray, q_robot: np.ndarray,
                       rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        """`mimic`, plus the reaction lag drawn for this recording (s): the truth a lag estimate is scored on."""
        t_robot = np.asarray(t_robot, dtype=float)
        q_robot = np.asarray(q_robot, dtype=float)
        if t_robot.ndim != 1 or q_robot.shape != (len(t_robot), 7):
            raise ValueError(f"t_robot (N,) and q_robot (N, 7) must match, got {t_robot.shape} and {q_robot.shape}")
        if len(t_robot) < 2 or np.any(np.diff(t_robot) <= 0):
            raise ValueError("t_robot must hold at least two strictly increasing times")
        t0, t1 = float(t_robot[0]), float(t_robot[-1])

        # The pose the person aims at, simulated on a fine uniform clock.
        grid = np.arange(t0, t1 + 1e-9, 1.0 / SIM_RATE_HZ)
        q_grid = np.stack([np.interp(grid, t_robot, q_robot[:, j]) for j in range(7)], axis=1)
        aim = robot_to_human(q_grid, self.correspondence)  # (G, 12)
        neutral = robot_to_human(np.deg2rad(NEUTRAL_ROBOT_DEG), self.correspondence)
        scale = 1.0 + self.amplitude_jitter * rng.standard_normal(N_ANGLES)
        aim = neutral + (aim - neutral) * scale

        # Following response: two first-order stages (a smooth, critically damped catch-up).
        k = (1.0 / SIM_RATE_HZ) / (self.response_s / 2.0 + 1.0 / SIM_RATE_HZ)
        for _ in range(2):
            aim, _ = lfilter([k], [1.0, k - 1.0], aim, axis=0, zi=(1.0 - k) * aim[:1])

        # The sensor's clock: its own rate, jitter, a few lost frames.
        lag = max(0.05, self.lag_s + self.lag_jitter_s * rng.standard_normal())
        end = t1 + lag + 3.0 * self.response_s
        t_h = t0 + np.arange(0.0, end - t0 + 1e-9, 1.0 / self.rate_hz)
        t_h = t_h + rng.uniform(-self.jitter_s, self.jitter_s, len(t_h))
        keep = rng.random(len(t_h)) >= self.drop_rate
        keep[[0, -1]] = True
        t_h = t_h[keep]

        seen = np.stack([np.interp(t_h - lag, grid, aim[:, i]) for i in range(N_ANGLES)], axis=1)
        phase = rng.uniform(0.0, 2.0 * np.pi, (2, N_ANGLES))
        freq = self.tremor_hz * (1.0 + 0.1 * rng.standard_normal(N_ANGLES))
        envelope = 1.0 + 0.3 * np.sin(2.0 * np.pi * 0.3 * t_h[:, None] + phase[1])
        tremor = self.tremor_deg * _TREMOR_WEIGHTS * envelope * np.sin(2.0 * np.pi * freq * t_h[:, None] + phase[0])
        noisy = seen + tremor + self.noise_deg * rng.standard_normal(seen.shape)
        angles = np.clip(self.saturate(noisy), self.range_low, self.range_high)
        return t_h, angles, lag


def _offsets(**named: float) -> tuple[float, ...]:
    """12 offsets from keyword names such as `jRightShoulder_y=3.0` (the rest zero)."""
    unknown = set(named) - set(ANGLE_NAMES)
    if unknown:
        raise KeyError(f"unknown angle(s) {sorted(unknown)}; valid names: {', '.join(ANGLE_NAMES)}")
    return tuple(float(named.get(name, 0.0)) for name in ANGLE_NAMES)


PROFILES: Final[dict[int, OperatorProfile]] = {
    1: OperatorProfile(
        1, "the training participant: literal mimicry, little girdle motion, steady hand",
        Correspondence(offsets_deg=_offsets(jRightT4Shoulder_x=-2.0, jRightT4Shoulder_z=-1.0,
                                            jRightShoulder_y=-2.0, jRightElbow_y=3.0, jRightWrist_z=1.0)),
        lag_s=0.30, lag_jitter_s=0.02, response_s=0.15, amplitude_jitter=0.02,
        noise_deg=0.4, tremor_deg=0.3, tremor_hz=7.0,
    ),
    2: OperatorProfile(
        2, "bigger shoulder movements, a stiffer forearm (limited pronation), recorded at 100 Hz",
        Correspondence(gains=(1.15, 1.15, 0.9, 1.1, 0.45, 0.75, 0.42), girdle_abduction=0.2, girdle_flexion=0.18,
                       offsets_deg=_offsets(jRightShoulder_y=6.0, jRightElbow_y=-5.0, jRightElbow_x=3.0)),
        lag_s=0.25, lag_jitter_s=0.03, response_s=0.12, amplitude_jitter=0.03,
        noise_deg=0.5, tremor_deg=0.4, tremor_hz=8.0, rate_hz=100.0, jitter_s=0.001,
        range_deg=ARM_RANGE_DEG[:7] + ((-75.0, 80.0),) + ARM_RANGE_DEG[8:],
    ),
    3: OperatorProfile(
        3, "the paper's participant 3: swings J1 with the trunk and shoulder girdle, slow to react",
        Correspondence(gains=(0.95, 0.9, 0.9, 0.9, 0.55, 0.75, 0.3), girdle_abduction=0.35, girdle_flexion=0.25,
                       trunk_abduction=0.35, offsets_deg=_offsets(jRightT4Shoulder_x=4.0, jRightT4Shoulder_y=-3.0,
                                                                  jRightT4Shoulder_z=2.0)),
        lag_s=0.45, lag_jitter_s=0.05, response_s=0.22, amplitude_jitter=0.05,
        noise_deg=0.6, tremor_deg=0.3, tremor_hz=6.0,
    ),
    4: OperatorProfile(
        4, "other gains (less rotation, more elbow), a shakier hand, the slowest reactions",
        Correspondence(gains=(0.85, 1.1, 0.7, 1.2, 0.5, 0.9, 0.4), girdle_abduction=0.1, girdle_flexion=0.1,
                       offsets_deg=_offsets(jRightShoulder_x=-4.0, jRightWrist_z=5.0, jRightElbow_y=4.0)),
        lag_s=0.55, lag_jitter_s=0.05, response_s=0.20, amplitude_jitter=0.04,
        noise_deg=0.8, tremor_deg=0.8, tremor_hz=5.0,
    ),
}


def get_profile(number: int) -> OperatorProfile:
    """A profile by number; an unknown one lists those that exist."""
    try:
        return PROFILES[int(number)]
    except (KeyError, ValueError):
        raise UnknownProfileError(f"unknown operator profile {number!r}; profiles: {', '.join(map(str, PROFILES))}") from None
