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

Not thread-safe: one owner calls it (the service calls it from its event loop only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.robots.description import RobotDescription
from app.robots.planning import braking_speed_scalar

#: s; a shorter step between targets counts as no time at all (nothing moves), which also keeps the braking law
#: away from the overflow of dividing by a vanishing dt.
MIN_DT = 1e-9
#: rad; the soft start is over once the command is this close to the target on every joint (a jittery source
#: may never be followed exactly, and "soft_start" on every frame would hide the clamps that matter).
SOFT_START_DONE = 0.02


@dataclass(frozen=True)
class SafetyConfig:
    position_margin: float = 0.035  # rad kept inside each position limit
    velocity_scale: float = 1.0  # fraction of description.velocity_limits used as the per-step clamp
    acceleration_scale: float = 1.0  # fraction of description.acceleration_limits
    watchdog_timeout: float = 0.2  # s without a target -> hold the last safe pose
    max_dt: float = 0.05  # s; the dt used for the clamps is min(real dt, max_dt)

    def __post_init__(self) -> None:
        for name in ("velocity_scale", "acceleration_scale", "watchdog_timeout", "max_dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyConfig.{name} must be a positive number, got {value}")
        if not (math.isfinite(self.position_margin) and self.position_margin >= 0):
            raise ValueError(f"SafetyConfig.position_margin must be >= 0, got {self.position_margin}")


@dataclass(frozen=True)
class SafetyResult:
    q: np.ndarray  # (dof,) the command to send
    actions: tuple[str, ...]  # what the filter did, e.g. ("clamped_velocity:joint_2",); () = unchanged
    accepted: bool  # False: the target was refused and q is the held pose


class SafetyFilter:
    """Clamps, refusals, watchdog, e-stop latch and soft start between target sources and a driver."""

    def __init__(self, description: RobotDescription, config: SafetyConfig = SafetyConfig()) -> None:
        self.description = description
        self.config = config
        lower, upper = description.limits()
        self.lower = lower + config.position_margin  # (dof,) rad, the band every command stays in
        self.upper = upper - config.position_margin
        if np.any(self.lower > self.upper):
            bad = [n for n, lo, hi in zip(description.joint_names, self.lower, self.upper, strict=True) if lo > hi]
            raise ValueError(f"position_margin {config.position_margin} rad leaves no range for {', '.join(bad)}")
        self.vmax = np.array(description.velocity_limits, dtype=float) * config.velocity_scale  # rad/s
        self.amax = np.array(description.acceleration_limits, dtype=float) * config.acceleration_scale  # rad/s^2
        self._continuous = np.array(description.continuous or (False,) * description.dof, dtype=bool)
        # plain-float copies for the per-joint hot path
        self._continuous_list = self._continuous.tolist()
        self._lower_list, self._upper_list = self.lower.tolist(), self.upper.tolist()
        self._vmax_list, self._amax_list = self.vmax.tolist(), self.amax.tolist()
        self._names = description.joint_names
        self._last = np.clip(np.array(description.home, dtype=float), self.lower, self.upper)
        self._velocity = np.zeros(description.dof)  # rad/s implied by the last two commands
        self._prev_goal: np.ndarray | None = None  # the last (clamped) goal, for the goal's own velocity
        self._t_last = 0.0  # s, time of the last command (or of arming)
        self._t_target = 0.0  # s, time of the last target received (the watchdog's reference)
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
        return self._last.copy()

    # -- life cycle ----------------------------------------------------------------------------------------------
    def arm(self, q_measured: np.ndarray, now: float) -> None:
        """Start from the measured pose (clipped into the band), at rest; the next target soft-starts."""
        q = np.array(q_measured, dtype=float)
        if q.shape != (self.description.dof,) or not np.all(np.isfinite(q)):
            raise ValueError(f"arm() needs a finite ({self.description.dof},) measured pose, got {q!r}")
        self._last = np.clip(q, self.lower, self.upper)
        self._velocity[:] = 0.0
        self._prev_goal = None
        self._t_last = self._t_target = float(now)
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
    def filter(self, q_raw: np.ndarray, now: float) -> SafetyResult:
        """The safe command for target `q_raw` (rad) received at `now` (s, a monotonic clock)."""
        now = float(now)
        real_dt = now - self._t_last if math.isfinite(now) else 0.0
        dt = min(max(real_dt, 0.0), self.config.max_dt)  # s, the step the clamps allow for
        if dt < MIN_DT:
            dt = 0.0
        gap = real_dt > self.config.max_dt  # a pause in the stream: the goal's velocity is unknown
        if math.isfinite(now):
            self._t_last = max(self._t_last, now)
            self._t_target = max(self._t_target, now)
        if not self._armed:
            return self._refuse("refused_unarmed")
        if self._estopped:
            return self._refuse("refused_estop")
        try:
            target = np.array(q_raw, dtype=float)
        except (TypeError, ValueError):
            return self._refuse("refused_shape")
        if target.shape != (self.description.dof,):
            return self._refuse("refused_shape")
        if not np.isfinite(target).all():
            return self._refuse("refused_nonfinite")
        return self._follow(target, dt, gap)

    def watchdog(self, now: float) -> SafetyResult | None:
        """A hold when targets were flowing and none came within `watchdog_timeout`; once per lapse."""
        if not (self._armed and self._streaming) or self._estopped:
            return None
        if float(now) - self._t_target <= self.config.watchdog_timeout:
            return None
        self._hold()
        return SafetyResult(q=self._last.copy(), actions=("watchdog_hold",), accepted=False)

    # -- internals -----------------------------------------------------------------------------------------------
    def _follow(self, target: np.ndarray, dt: float, gap: bool) -> SafetyResult:
        # The hot path, per joint in plain Python floats: for seven joints that is several times faster than
        # small-array numpy (whose per-call overhead dominates) and gives the same IEEE results op for op.
        actions: list[str] = ["soft_start"] if self._soft_start else []
        names = self._names
        last = self._last.tolist()
        tgt = target.tolist()
        lower, upper = self._lower_list, self._upper_list
        vmax, amax = self._vmax_list, self._amax_list
        vel = self._velocity.tolist()
        prev = None if self._prev_goal is None or gap else self._prev_goal.tolist()
        continuous = self._continuous_list
        two_pi = 2.0 * math.pi
        goals, out, new_vel = [0.0] * len(tgt), [0.0] * len(tgt), [0.0] * len(tgt)
        clamped_pos, outside_pos, too_fast_v, limited_a = [], [], [], []
        any_limited, all_close = False, True
        for j, t in enumerate(tgt):
            lj = last[j]
            if continuous[j]:
                u = lj + (t - lj + math.pi) % two_pi - math.pi  # the turn nearest the last command
                if abs(u - t) > 1e-9:  # whole turns; below that it is rounding, keep the input
                    actions.append(f"unwrapped:{names[j]}")
                    t = u
            g = min(max(t, lower[j]), upper[j])
            clamped = g != t
            if clamped:
                clamped_pos.append(names[j])
            goals[j] = g
            error = g - lj
            if dt > 0.0:
                # move with the goal's own velocity, plus close the rest no faster than still allows stopping on it
                v_goal = (g - prev[j]) / dt if prev is not None else 0.0
                rest = error - v_goal * dt
                adt = amax[j] * dt
                v = v_goal + ((rest > 0.0) - (rest < 0.0)) * braking_speed_scalar(abs(rest), amax[j], dt)
                v = min(max(v, vel[j] - adt), vel[j] + adt)
                v = min(max(v, -vmax[j]), vmax[j])
                q = lj + v * dt
                on_goal = abs(q - g) <= 1e-10
                if on_goal:
                    q = g
                if q < lower[j] or q > upper[j]:  # braking overshoot at a limit: the limit wins
                    if not clamped:
                        outside_pos.append(names[j])
                    q = min(max(q, lower[j]), upper[j])
                new_vel[j] = (q - lj) / dt
                if not on_goal:
                    any_limited = True
                    (too_fast_v if abs(error / dt) > vmax[j] else limited_a).append(names[j])
            else:  # no time has passed: nothing may move (the velocity estimate is kept)
                q = lj
                new_vel[j] = vel[j]
                if abs(error) > 1e-12:
                    any_limited = True
                    too_fast_v.append(names[j])
            out[j] = q
            if abs(g - q) > SOFT_START_DONE:
                all_close = False
        actions += [f"clamped_position:{n}" for n in clamped_pos + outside_pos]
        actions += [f"clamped_velocity:{n}" for n in too_fast_v]
        actions += [f"clamped_acceleration:{n}" for n in limited_a]
        if self._soft_start and (not any_limited or all_close):
            self._soft_start = False  # the goal is reached: the ramp is over
        q_arr = np.array(out)
        self._velocity = np.array(new_vel)
        self._last = q_arr
        self._prev_goal = np.array(goals)
        self._holding = False
        self._streaming = True
        return SafetyResult(q=q_arr.copy(), actions=tuple(actions), accepted=True)

    def _refuse(self, reason: str) -> SafetyResult:
        self._hold()
        return SafetyResult(q=self._last.copy(), actions=(reason,), accepted=False)

    def _hold(self) -> None:
        """Stop at the last command; the next accepted target ramps up from rest."""
        self._velocity[:] = 0.0
        self._prev_goal = None
        self._holding = True
        self._streaming = False
        self._soft_start = True
