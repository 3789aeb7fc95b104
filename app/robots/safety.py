"""The safety filter: the only way a joint target reaches a driver.

Every source of targets (the learned mapping, a demonstration, a console slider) goes through
`SafetyFilter.filter(q_raw, now)`, and only its `SafetyResult.q` is sent. It guarantees, whatever comes in:

- every command lies inside `[lower + margin, upper - margin]` of the description's limits;
- consecutive commands differ by at most `vmax * min(dt, max_dt)` per joint (`dt`: time between the calls),
  and the implied joint velocity changes by at most `amax * min(dt, max_dt)` per call while a target is being
  followed. Each joint moves with the target's own velocity (from the last two targets) plus a closing speed
  that still allows stopping on the target (`|v| <= sqrt(2 a |error|)`, in discrete form): smooth input within
  both bounds is sent unchanged (no lag), and a jump is approached without overshoot;
- a target with NaN/inf or of the wrong shape is refused and the last command is held;
- when no target arrives within `watchdog_timeout`, `watchdog(now)` returns a hold of the last command;
- `estop()` latches: every target is refused (the last command held) until `reset(q_measured, now)`;
- after `arm`, `reset` or any hold the arm is treated as at rest, so the first target is approached by the
  velocity and acceleration clamps from the current pose (a soft start), never jumped to.

With a `CollisionGuard` (`app.robots.collision_guard`; the service always passes one), also:

- no command puts the arm's collision model in contact with itself (the checked pairs) or the workcell, and no
  step between two consecutive commands crosses a contact (the straight joint-space segment is checked);
- near contact (1 cm self, 2 cm scene) a step that comes closer is slowed by MoveIt Servo's exponential law,
  a step that would reach contact is held; near a singularity a step that makes it worse is slowed, then held.
  Such a step may brake harder than `amax` (as any hold does); moving away is never slowed.

A hold stops the command where it is (zero commanded velocity); the driver brakes within its own limits.
Joints marked continuous in the description are unwrapped to the turn nearest the last command before
clamping, so a target crossing +-180 deg moves the short way.

Every decision is reported in `SafetyResult.actions` (empty: the target was sent unchanged). Vocabulary:

    soft_start                    ramping toward the first target after arm/reset/hold (until within
                                  SOFT_START_DONE of it)
    unwrapped:<joint>             a continuous joint's target moved by whole turns to the nearest one
    clamped_position:<joint>      the target was outside the joint's limits minus the margin
    clamped_velocity:<joint>      reaching the target would need more than the joint's velocity limit
    clamped_acceleration:<joint>  the change of velocity (speeding up, or braking toward the target) was limited
    refused_unarmed               no `arm()` yet: nothing is sent but the held pose
    refused_estop                 the e-stop latch is set
    refused_shape                 the target is not a (dof,) vector of numbers
    refused_nonfinite             the target has NaN or inf
    watchdog_hold                 (from `watchdog`) no target within the timeout
    collision_slowdown:<a>/<b>:<m>  the step was slowed: `a` and `b` (links, or a link and a workcell object)
                                  are `m` metres apart and closing (the nearest entry)
    collision_stop:<a>/<b>:<m>    the step would reach or cross contact: held (not sent)
    singularity_slowdown:<cond>   the step was slowed: the tool Jacobian's condition number is rising past 17
    singularity_stop:<cond>       the step would take it past 30: held (not sent)

Not thread-safe: one owner calls it (the servo loop, from its tick thread only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from app.core.config import Settings
from app.robots import safety_kernel
from app.robots.collision_guard import STOP_ANY, CollisionGuard
from app.robots.description import RobotDescription

#: s; a shorter step between targets counts as no time at all (nothing moves), which also keeps the braking law
#: away from the overflow of dividing by a vanishing dt.
MIN_DT = 1e-9
#: rad; the soft start is over once the command is this close to the target on every joint (a jittery source
#: may never be followed exactly, and "soft_start" on every frame would hide the clamps that matter).
SOFT_START_DONE = 0.02
_SETTINGS = Settings.model_fields


@dataclass(frozen=True)
class SafetyConfig:
    """The filter's parameters; the three a service sets take their defaults from `Settings`, defined once."""

    position_margin: float = _SETTINGS["position_margin"].default  # rad kept inside each position limit
    velocity_scale: float = _SETTINGS["velocity_scale"].default  # fraction of velocity_limits: the per-step clamp
    acceleration_scale: float = 1.0  # fraction of description.acceleration_limits
    watchdog_timeout: float = _SETTINGS["watchdog_timeout"].default  # s without a target -> hold the last pose
    max_dt: float = 0.05  # s; the dt used for the clamps is min(real dt, max_dt)

    def __post_init__(self) -> None:
        for name in ("velocity_scale", "acceleration_scale", "watchdog_timeout", "max_dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyConfig.{name} must be a positive number, got {value}")
        if not (math.isfinite(self.position_margin) and self.position_margin >= 0):
            raise ValueError(f"SafetyConfig.position_margin must be >= 0, got {self.position_margin}")


class SafetyResult(NamedTuple):
    """Immutable (a NamedTuple: the hot path builds one per frame)."""

    q: np.ndarray  # (dof,) the command to send
    actions: tuple[str, ...]  # what the filter did, e.g. ("clamped_velocity:joint_2",); () = unchanged
    accepted: bool  # False: the target was refused and q is the held pose


class SafetyFilter:
    """Clamps, refusals, watchdog, e-stop latch and soft start between target sources and a driver."""

    def __init__(self, description: RobotDescription, config: SafetyConfig = SafetyConfig(),
                 collision: CollisionGuard | None = None) -> None:
        self.description = description
        self.config = config
        self.collision = collision
        lower, upper = description.limits()
        self.lower = lower + config.position_margin  # (dof,) rad, the band every command stays in
        self.upper = upper - config.position_margin
        if np.any(self.lower > self.upper):
            bad = [n for n, lo, hi in zip(description.joint_names, self.lower, self.upper, strict=True) if lo > hi]
            raise ValueError(f"position_margin {config.position_margin} rad leaves no range for {', '.join(bad)}")
        self.vmax = np.array(description.velocity_limits, dtype=float) * config.velocity_scale  # rad/s
        self.amax = np.array(description.acceleration_limits, dtype=float) * config.acceleration_scale  # rad/s^2
        self._continuous = np.array(description.continuous or (False,) * description.dof, dtype=bool)
        self._limits = np.ascontiguousarray(np.stack([self.lower, self.upper, self.vmax, self.amax]))
        self._names = description.joint_names
        # rows: the last command, the velocity (rad/s) the last two commands imply, the last (clamped) goal
        self._state = np.zeros((3, description.dof))
        self._state[safety_kernel.LAST] = np.clip(np.array(description.home, dtype=float), self.lower, self.upper)
        self._has_prev_goal = False  # False after arming or a hold: the goal's velocity is unknown
        self._clock = np.zeros(2)  # s: [last command (or arming), last target received (the watchdog's)]
        # what `safety_kernel.step` takes after (target, now, clock, state, has_prev, refuse); all fixed objects
        self._step_tail = (self._limits, self._continuous, config.max_dt, MIN_DT, SOFT_START_DONE)
        self._armed = False
        self._estopped = False
        self._holding = False
        self._soft_start = False
        self._streaming = False  # an accepted target since the last hold: a lapse is worth a watchdog hold

    # -- state ---------------------------------------------------------------------------------------------------
    @property
    def estopped(self) -> bool:
        return self._estopped

    @property
    def holding(self) -> bool:
        """True after a refusal, watchdog hold or e-stop, until a target is accepted again."""
        return self._holding

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def soft_starting(self) -> bool:
        return self._soft_start

    @property
    def last_command(self) -> np.ndarray:
        """(dof,) the last command the filter issued (a copy)."""
        return self._state[safety_kernel.LAST].copy()

    # -- life cycle ----------------------------------------------------------------------------------------------
    def arm(self, q_measured: np.ndarray, now: float) -> None:
        """Start from the measured pose (clipped into the band), at rest; the next target soft-starts."""
        q = np.array(q_measured, dtype=float)
        if q.shape != (self.description.dof,) or not np.all(np.isfinite(q)):
            raise ValueError(f"arm() needs a finite ({self.description.dof},) measured pose, got {q!r}")
        self._state[safety_kernel.LAST] = np.clip(q, self.lower, self.upper)
        self._state[safety_kernel.VELOCITY] = 0.0
        if self.collision is not None:
            self.collision.reset(self._state[safety_kernel.LAST])
        self._has_prev_goal = False
        self._clock[:] = float(now)
        self._armed = True
        self._holding = False
        self._soft_start = True
        self._streaming = False

    def estop(self) -> None:
        """Latch the e-stop: every later target is refused (the last command held) until `reset`."""
        self._estopped = True
        self._hold()

    def reset(self, q_measured: np.ndarray, now: float) -> None:
        """Clear the e-stop latch and re-arm from the measured pose (a soft start again)."""
        self.arm(q_measured, now)
        self._estopped = False

    # -- the filter ----------------------------------------------------------------------------------------------
    def filter(self, q_raw: np.ndarray, now: float, *, fresh: bool = True) -> SafetyResult:
        """The safe command for target `q_raw` (rad) received at `now` (s, a monotonic clock). `fresh=False`:
        the target is the one given before, held between inputs (the servo loop's ticks between frames): the
        command moves toward it as usual, but the watchdog still counts from the last fresh one."""
        t_target = self._clock[safety_kernel.T_TARGET]
        # One compiled call: the clock, the shape and finiteness checks and the per-joint law
        # (app.robots.safety_kernel). A target the kernel's signature does not take (a list, another dtype, a
        # strided view, an empty list; numba's dispatcher raises TypeError or ValueError) is converted first;
        # one that cannot be is refused.
        refuse = not self._armed or self._estopped
        target = self._state[safety_kernel.LAST] if refuse else q_raw
        try:
            q, flags, status = safety_kernel.step(target, now, self._clock, self._state, self._has_prev_goal, refuse,
                                                  *self._step_tail)
        except (TypeError, ValueError):
            now = float(now)
            try:
                target = np.ascontiguousarray(q_raw, dtype=np.float64)
                if target.ndim != 1:
                    raise ValueError("not a vector")
            except (TypeError, ValueError):
                target = np.empty(0)  # the kernel refuses it (wrong shape) after updating the clock
            q, flags, status = safety_kernel.step(target, now, self._clock, self._state, self._has_prev_goal, refuse,
                                                  *self._step_tail)
        if not fresh:
            self._clock[safety_kernel.T_TARGET] = t_target
        if status >= safety_kernel.REFUSED:
            return self._refuse("refused_unarmed" if not self._armed else "refused_estop" if self._estopped
                                else "refused_shape" if status & safety_kernel.WRONG_SHAPE else "refused_nonfinite")
        if self.collision is not None:
            checked = self.collision.check(q)  # q becomes what may be sent (scaled, or the last command)
            if checked:
                return self._collision(q, checked, flags, status)
        self._has_prev_goal = True
        actions: tuple[str, ...] = ()
        if self._soft_start:
            actions = ("soft_start",)
            if not status & safety_kernel.ANY_LIMITED or status & safety_kernel.ALL_CLOSE:
                self._soft_start = False  # the goal is reached: the ramp is over
        if status & safety_kernel.ANY_FLAG:  # only a step that did something worth reporting pays for words
            actions += self._words(flags.tolist())
        self._holding = False
        self._streaming = True
        return SafetyResult(q, actions, True)

    def keep(self, now: float) -> np.ndarray:
        """The command stays where it is, at rest, through `now` (the servo loop's ticks with no target to
        follow); returns it. The clamps of the next target count from `now`, so a target after a long hold
        still moves at most one step's worth."""
        self._clock[safety_kernel.T_LAST] = max(self._clock[safety_kernel.T_LAST], float(now))
        self._state[safety_kernel.VELOCITY] = 0.0
        self._has_prev_goal = False
        return self.last_command

    def watchdog(self, now: float) -> SafetyResult | None:
        """A hold when targets were flowing and none came within `watchdog_timeout`; once per lapse."""
        if not (self._armed and self._streaming) or self._estopped:
            return None
        if float(now) - self._clock[safety_kernel.T_TARGET] <= self.config.watchdog_timeout:
            return None
        self._hold()
        return SafetyResult(q=self.last_command, actions=("watchdog_hold",), accepted=False)

    # -- internals -----------------------------------------------------------------------------------------------
    def _words(self, flags: list[int]) -> tuple[str, ...]:
        """The actions for the kernel's per-joint flags, in the vocabulary's order."""
        names = self._names
        k = safety_kernel
        words = [f"unwrapped:{names[j]}" for j, f in enumerate(flags) if f & k.UNWRAPPED]
        words += [f"clamped_position:{names[j]}" for j, f in enumerate(flags) if f & k.CLAMPED_POSITION]
        words += [f"clamped_position:{names[j]}" for j, f in enumerate(flags) if f & k.OUTSIDE_POSITION]
        words += [f"clamped_velocity:{names[j]}" for j, f in enumerate(flags) if f & k.CLAMPED_VELOCITY]
        words += [f"clamped_acceleration:{names[j]}" for j, f in enumerate(flags) if f & k.CLAMPED_ACCELERATION]
        return tuple(words)

    def _collision(self, q: np.ndarray, checked: int, flags: np.ndarray, status: int) -> SafetyResult:
        """A step the collision guard slowed (`q`: the scaled command) or held (`q`: the last command);
        `checked`: the guard's status, `flags`, `status`: the joint law's."""
        words = self.collision.words(checked) if self.collision is not None else ()
        if checked & STOP_ANY:
            self._state[safety_kernel.LAST] = q
            self._hold()
            return SafetyResult(q=q, actions=words, accepted=False)
        state = self._state
        state[safety_kernel.LAST] = q
        state[safety_kernel.VELOCITY] *= self.collision.scale if self.collision is not None else 1.0
        self._has_prev_goal = False  # the goal was not followed at its own speed
        self._holding = False
        self._streaming = True
        clamps = self._words(flags.tolist()) if status & safety_kernel.ANY_FLAG else ()
        return SafetyResult(q, (("soft_start",) if self._soft_start else ()) + clamps + words, True)

    def _refuse(self, reason: str) -> SafetyResult:
        self._hold()
        return SafetyResult(q=self.last_command, actions=(reason,), accepted=False)

    def _hold(self) -> None:
        """Stop at the last command; the next accepted target ramps up from rest."""
        self._state[safety_kernel.VELOCITY] = 0.0
        self._has_prev_goal = False
        self._holding = True
        self._streaming = False
        self._soft_start = True
