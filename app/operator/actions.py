"""The paper's 86 demonstration actions: 74 single-joint actions and 12 multi-joint start/end poses.

"Single-joint" is from the operator's perspective: in each of the 74 one human motion changes (shoulder
abduction, flexion, upper-arm rotation, elbow flexion, forearm pronation, wrist flexion, wrist deviation, or a
diagonal wrist motion), at several amplitudes and in both directions, from four neutral arm poses. Under the
operator model's correspondence (app.operator.model) each is the motion of one robot joint; the wrist-flexion
and diagonal actions start from the relaxed wrist bend (J6 = -30) turned into the flexion (or diagonal) plane:
J5 turned by alpha, J7 by -alpha. They rest where the person's wrist shows alpha, never at the straight wrist,
where alpha is invisible (docs/operator_model.md). The 12 multi-joint actions are random start/end poses (fixed seed) inside the training
ranges, kept only when a person can mimic them: every angle of the path inside the arm's comfortable range,
and at both ends a wrist bent enough (|J6| >= 15 deg) for the person's wrist to show J7.

Each action is played there and back (start -> target -> start) with a hold at each via point. Everything is
a module constant, so the console can list the actions by name and the dataset is reproducible.

    from app.operator.actions import ACTIONS, get_action
    t, q = action_trajectory(get_action("shoulder-abduction-60@forward"))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from app.operator import model
from app.operator.model import NOMINAL, Correspondence, robot_to_human
from app.operator.profiles import ARM_RANGE_DEG
from app.robots import gen3
from app.robots.planning import plan_joint_trajectory, resample

#: Seconds the robot rests at every via point (the operator settles into the pose).
HOLD_S: Final = 0.65
#: The seed of the multi-joint start/end poses (part of the action set's definition, not of a dataset build).
MULTI_SEED: Final = 86
MULTI_COUNT: Final = 12
#: No action rests with the wrist straighter than this (|J6|, deg): there alpha = -J7 cannot be seen.
MIN_REST_BEND_DEG: Final = 15.0

_LO = np.array([r[0] for r in gen3.TRAINING_RANGES_DEG])
_HI = np.array([r[1] for r in gen3.TRAINING_RANGES_DEG])

#: Four neutral arm poses (robot deg, alpha = 0, J7 = 0; J6 = -30: the hand's relaxed slight ulnar deviation).
BASE_POSES: Final[dict[str, tuple[float, ...]]] = {
    "forward": gen3.START_DEG,  # the experiment's start: the arm stretched forward
    "bent": (30.0, 80.0, 30.0, -90.0, 45.0, -30.0, 0.0),  # slightly out and up, elbow half bent
    "raised": (60.0, 70.0, 45.0, -75.0, 90.0, -30.0, 0.0),  # out to the side and up, forearm pronated
    "low": (15.0, 105.0, 60.0, -105.0, -45.0, -30.0, 0.0),  # low, rotated in, elbow bent, supinated
}

#: (human motion, robot joint index, wrist alpha in deg, {pose: robot target values of that joint}).
_SINGLE: Final = (
    ("shoulder", 0, 0.0, {"forward": (-15, 30, 60, 90), "bent": (-15, 75), "raised": (15, 90), "low": (-15, 60)}),
    ("flexion", 1, 0.0, {"forward": (60, 75, 105, 120), "bent": (60, 110), "raised": (60, 110), "low": (70, 120)}),
    ("rotation", 2, 0.0, {"forward": (-15, 30, 60, 90), "bent": (-15, 75), "raised": (0, 90), "low": (15, 90)}),
    ("elbow", 3, 0.0, {"forward": (-75, -90, -105, -120), "bent": (-60, -120), "raised": (-60, -110),
                       "low": (-70, -120)}),
    ("forearm", 4, 0.0, {"forward": (-90, -45, 90, 180), "bent": (-60, 150), "raised": (0, 180), "low": (-90, 90)}),
    ("wrist-flexion", 5, 90.0, {"forward": (-90, -60, 15, 30), "bent": (-90, 30), "raised": (-90, 30),
                                "low": (-90, 30)}),
    ("wrist-deviation", 5, 0.0, {"forward": (-90, -60, 15, 30), "bent": (-90, 30), "raised": (-90, 30),
                                 "low": (-90, 30)}),
    ("wrist-diagonal", 5, 45.0, {"forward": (-90, 30), "bent": (-90, 30)}),
)

# Human names of each motion's two directions (positive, negative change of the human angle it drives).
_DIRECTIONS: Final = {
    "shoulder": ("shoulder-abduction", "shoulder-adduction"),
    "flexion": ("shoulder-flexion", "shoulder-extension"),
    "rotation": ("internal-rotation", "external-rotation"),
    "elbow": ("elbow-flexion", "elbow-extension"),
    "forearm": ("pronation", "supination"),
    "wrist-flexion": ("wrist-flexion", "wrist-extension"),
    "wrist-deviation": ("ulnar-deviation", "radial-deviation"),
    "wrist-diagonal": ("wrist-flexion-ulnar", "wrist-extension-radial"),
}
# The human angle whose change names each motion's direction.
_HUMAN_ANGLE: Final = {"shoulder": model.SH_X, "flexion": model.SH_Z, "rotation": model.SH_Y,
                       "elbow": model.EL_Z, "forearm": model.EL_Y, "wrist-flexion": model.WR_Z,
                       "wrist-deviation": model.WR_X, "wrist-diagonal": model.WR_Z}
#: Names use the whole shoulder motion (no girdle share), so "abduction-30" is 30 deg of arm swing.
_NAMING: Final = Correspondence(girdle_abduction=0.0, girdle_flexion=0.0)


@dataclass(frozen=True)
class Action:
    """One demonstration: the robot moves through `via_deg` (start, target, start), resting at each."""

    id: int
    name: str
    kind: str  # "single" or "multi"
    motion: str  # the human motion ("elbow", "forearm", ...) or "multi-joint"
    description: str
    via_deg: tuple[tuple[float, ...], ...]

    @property
    def via_rad(self) -> np.ndarray:
        return np.deg2rad(np.array(self.via_deg, dtype=float))  # (K, 7)

    @property
    def start_rad(self) -> np.ndarray:
        return self.via_rad[0]


def _with_alpha(pose: tuple[float, ...], alpha: float) -> np.ndarray:
    """The pose with the wrist turned so J6 bends along alpha: J5 + alpha, J7 = -alpha (the forearm's roll
    J5 + J7 unchanged). The relaxed J6 = -30 deg bend then lies in the alpha plane, so the person holds the
    wrist slightly flexed (alpha = 90) instead of slightly ulnar-deviated: every rest pose shows its alpha."""
    p = np.array(pose, dtype=float)
    p[4] += alpha
    p[6] = -alpha
    return p


def _single_actions() -> list[tuple[str, str, str, tuple]]:
    out = []
    for motion, joint, alpha, per_pose in _SINGLE:
        angle = _HUMAN_ANGLE[motion]
        for pose_name, targets in per_pose.items():
            start = _with_alpha(BASE_POSES[pose_name], alpha)
            for target in targets:
                end = start.copy()
                end[joint] = target
                change = (robot_to_human(np.deg2rad(end), _NAMING) - robot_to_human(np.deg2rad(start), _NAMING))[angle]
                words = _DIRECTIONS[motion][0 if change >= 0 else 1]
                name = f"{words}-{abs(change):.0f}@{pose_name}"
                text = (f"{words.replace('-', ' ')} by about {abs(change):.0f} deg from the '{pose_name}' pose "
                        f"(robot joint {joint + 1} from {start[joint]:.0f} to {target:.0f} deg)")
                out.append((name, motion, text, (tuple(start), tuple(end), tuple(start))))
    return out


def _comfortable(q_deg: np.ndarray) -> bool:
    """Whether a person can hold these robot poses: every nominal angle well inside the arm's range."""
    h = robot_to_human(np.deg2rad(q_deg), NOMINAL)
    lo = np.array([r[0] for r in ARM_RANGE_DEG])
    hi = np.array([r[1] for r in ARM_RANGE_DEG])
    knee = 0.15 * (hi - lo)
    return bool(np.all((h > lo + knee) & (h < hi - knee)))


def _random_pose_pairs(count: int, seed: int, prefix: str) -> list[tuple[str, str, str, tuple]]:
    """`count` random start/end poses a person can mimic, from a large random pool (rejection sampling)."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, str, str, tuple]] = []
    drawn = 0
    while len(out) < count:
        drawn += 1
        if drawn > 10_000 * count:
            raise RuntimeError(f"could not find {count} mimicable multi-joint poses; check the ranges")
        start, end = np.round(rng.uniform(_LO, _HI, (2, 7)))
        moving = np.abs(end - start) >= 15.0
        if moving.sum() < 3:
            continue
        # At rest the person's wrist must show alpha (J7): a straight wrist hides it (docs/operator_model.md).
        if min(abs(start[5]), abs(end[5])) < MIN_REST_BEND_DEG:
            continue
        path = start + np.linspace(0.0, 1.0, 11)[:, None] * (end - start)
        if not _comfortable(path):
            continue
        # A mimicable change: the person can see and copy it (the human angles move at most 150 deg in all).
        change = np.abs(robot_to_human(np.deg2rad(end)) - robot_to_human(np.deg2rad(start))).sum()
        if change > 150.0:
            continue
        k = len(out) + 1
        joints = ", ".join(f"J{j + 1}" for j in np.flatnonzero(moving))
        out.append((f"{prefix}-{k:02d}", "multi-joint",
                    f"multi-joint pose pair {k} (moving {joints}), one of {drawn} random pairs drawn so far",
                    (tuple(start), tuple(end), tuple(start))))
    return out


def _multi_actions() -> list[tuple[str, str, str, tuple]]:
    return _random_pose_pairs(MULTI_COUNT, MULTI_SEED, "multi-joint")


def random_actions(count: int, seed: int, *, first_id: int = 1000, prefix: str = "novel") -> tuple[Action, ...]:
    """Further mimicable multi-joint actions, not in `ACTIONS` (ids from `first_id`): configurations a model
    trained on the 86 actions has never seen, for evaluation."""
    if seed == MULTI_SEED:
        raise ValueError(f"seed {MULTI_SEED} draws the 12 training multi-joint actions; pick another")
    return tuple(Action(first_id + i, n, "multi", m, d, tuple(tuple(float(x) for x in p) for p in v))
                 for i, (n, m, d, v) in enumerate(_random_pose_pairs(count, seed, prefix)))


def _build() -> tuple[Action, ...]:
    single = [(n, m, d, v, "single") for n, m, d, v in _single_actions()]
    multi = [(n, m, d, v, "multi") for n, m, d, v in _multi_actions()]
    actions = tuple(Action(i, n, kind, m, d, tuple(tuple(float(x) for x in p) for p in v))
                    for i, (n, m, d, v, kind) in enumerate(single + multi))
    names = [a.name for a in actions]
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise RuntimeError(f"duplicate action names: {dupes}")
    return actions


ACTIONS: Final[tuple[Action, ...]] = _build()
ACTION_NAMES: Final[tuple[str, ...]] = tuple(a.name for a in ACTIONS)
SINGLE_COUNT: Final = sum(a.kind == "single" for a in ACTIONS)

#: Further multi-joint demonstrations beyond the paper's 86 (`EXTRA_ACTIONS`): drawn like the 12 (mimicable
#: random start/end poses) with their own seed, ids from `EXTRA_FIRST_ID`. The paper's configuration trains on
#: the 86 alone; the default adds these (docs/learning.md: they cover multi-joint configurations the 74
#: single-joint actions never reach). All of them train: the held-out actions stay the 86's, so both
#: configurations are judged on the same frames.
EXTRA_SEED: Final = 7
EXTRA_COUNT: Final = 48
EXTRA_FIRST_ID: Final = 100
EXTRA_ACTIONS: Final[tuple[Action, ...]] = random_actions(EXTRA_COUNT, EXTRA_SEED, first_id=EXTRA_FIRST_ID,
                                                          prefix="multi-joint-extra")
#: The demonstration sets a mapper can be trained on, by name.
ACTION_SETS: Final[dict[str, tuple[Action, ...]]] = {"paper": ACTIONS, "extended": ACTIONS + EXTRA_ACTIONS}
#: What a dataset is built from unless told otherwise (`embody dataset operator`, `embody train default`).
DEFAULT_ACTION_SET: Final = "extended"


def is_extra(action_id: np.ndarray) -> np.ndarray:
    """(N,) bool: the ids of `EXTRA_ACTIONS`."""
    a = np.asarray(action_id)
    return (a >= EXTRA_FIRST_ID) & (a < EXTRA_FIRST_ID + EXTRA_COUNT)


def get_action(name: str) -> Action:
    """An action by name; an unknown name lists the valid ones."""
    for action in ACTIONS:
        if action.name == name:
            return action
    raise KeyError(f"unknown action {name!r}; actions: {', '.join(ACTION_NAMES)}")


def plan_through(via_rad: np.ndarray, rate_hz: float, *, hold_s: float = HOLD_S,
                 vmax: float = gen3.VELOCITY_LIMIT, amax: float = gen3.ACCELERATION_LIMIT
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Rest-to-rest plans through via points, resting `hold_s` at each: `(t (M,), q (M, 7))` at `rate_hz`.

    Starts with a hold at the first via point and ends with one at the last, so a person who lags behind the
    robot still finishes each move inside the recording.
    """
    via = np.asarray(via_rad, dtype=float)
    hold_n = max(1, round(hold_s * rate_hz))
    pieces = [np.repeat(via[:1], hold_n, axis=0)]
    for a, b in zip(via[:-1], via[1:], strict=True):
        times, q = plan_joint_trajectory(a, b, vmax, amax)
        _, samples = resample(times, q, rate_hz)
        pieces.append(samples[1:])
        pieces.append(np.repeat(samples[-1:], hold_n, axis=0))
    q = np.concatenate(pieces)
    return np.arange(len(q)) / rate_hz, q


def action_trajectory(action: Action, rate_hz: float = 250.0, *, hold_s: float = HOLD_S
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The planned robot motion of one action, `(t (M,), q (M, 7) rad)` at `rate_hz`, t from 0."""
    return plan_through(action.via_rad, rate_hz, hold_s=hold_s)
