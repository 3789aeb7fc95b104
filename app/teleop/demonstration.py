"""Demonstration takes: the paper's data-collection loop, made interactive.

A take: the service switches to `mode = "demonstration"` (operator frames are recorded, they do not drive the
robot); the robot plays a demonstration action (app.operator.actions: one of the 86, or a start and end pose the
operator picks) through `service.command_direct`, i.e. through the same safety filter as teleoperation, in real
time; the operator mimics it. The take collects the robot trajectory as sent (server monotonic time, q) and the
operator frames (server receive time, angles) through a tap on the service, then holds the final pose for
`tail_s` so a lagging person finishes inside the take, and switches back to teleoperation.

Pairing (`Take.pairs`) follows the operator dataset (app.learning.operator_dataset): the person's lag behind
the robot is estimated from the take itself (speed cross-correlation), both recordings go through cubic splines
and are sampled at 40 Hz, the human `lag` later than the robot; each pair is the operator's 12 angles and the
robot window [q(t), q(t + 0.1 s)] as (cos, sin) features, encoded by the active bundle's VAE encoder (its mean).
`keep` stores the take as a demonstration MCAP recording (`/operator/frame`, `/robot/target`, `/demo/pair`,
`/events`), the input of a mapper fine-tune; `discard` drops it so the operator can redo it.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from app.learning.bundle import load_bundle
from app.learning.features import robot_features
from app.learning.operator_dataset import estimate_lag, pair_action
from app.learning.vae import encode_means
from app.operator.actions import get_action, plan_through
from app.recording import topics
from app.robots.description import RobotDescription
from app.robots.planning import plan_joint_trajectory, resample
from app.teleop.arm_view import ArmView
from app.teleop.models_store import ActiveModel
from app.teleop.recordings import RecordingManager
from app.teleop.taps import Tap, Taps

log = logging.getLogger("embody.demonstration")

#: Robot command rate of a take (Hz): smooth for the safety filter, cheap for the loop.
COMMAND_RATE_HZ = 100.0
#: Longest lag (s) searched for one take. A person follows a demonstration well within a second; with a single
#: there-and-back action a longer search can match the operator's return move to the robot's outward one.
MAX_LAG_S = 1.0
#: Seconds the robot holds the final pose after the motion, so a lagging operator finishes inside the take.
TAIL_S = 1.2


@dataclass
class Take:
    """One demonstration take: what the robot did and what the operator did, on the server's monotonic clock."""

    number: int
    action: str
    via_deg: list[list[float]]
    started: float = field(default_factory=time.time)
    robot_t: list[float] = field(default_factory=list)
    robot_q: list[list[float]] = field(default_factory=list)  # as sent, after the safety filter
    targets: list[dict[str, Any]] = field(default_factory=list)
    frames: list[dict[str, Any]] = field(default_factory=list)
    finished: bool = False
    error: str | None = None
    lag_s: float | None = None

    @property
    def human_t(self) -> np.ndarray:
        return np.array([f["recv_t"] for f in self.frames], dtype=float)

    @property
    def human_angles(self) -> np.ndarray:
        return np.array([f["angles"] for f in self.frames], dtype=float).reshape(-1, 12)

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (K,) s from the take's start, angles (K, 12) deg, windows (K, 2, 14)) at 40 Hz; see the module."""
        t_r, q_r = _strictly_increasing(np.asarray(self.robot_t), np.asarray(self.robot_q, dtype=float))
        t_h, a_h = _strictly_increasing(self.human_t, self.human_angles)
        if len(t_r) < 10:
            raise ValueError(f"take {self.number}: only {len(t_r)} robot samples; the action did not play")
        if len(t_h) < 10:
            raise ValueError(f"take {self.number}: only {len(t_h)} operator frames arrived during the take: is the "
                             "operator's source connected?")
        if t_h[-1] - t_h[0] < 0.5 * (t_r[-1] - t_r[0]):
            raise ValueError(f"take {self.number}: operator frames cover {t_h[-1] - t_h[0]:.1f} s of a "
                             f"{t_r[-1] - t_r[0]:.1f} s take: the source stopped during it")
        lag = estimate_lag([(t_r, q_r)], [(t_h, a_h)], max_lag_s=MAX_LAG_S)
        self.lag_s = float(lag)
        t, angles, q, q_next = pair_action(t_r, q_r, t_h, a_h, lag)
        windows = np.stack([robot_features(q), robot_features(q_next)], axis=1)  # (K, 2, 14)
        return t - t_r[0], angles, windows


def _strictly_increasing(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if len(t) == 0:
        return t, x
    keep = np.concatenate(([True], np.diff(t) > 1e-6))
    return t[keep], x[keep]


def encode_windows(bundle_path: Any, windows: np.ndarray) -> np.ndarray:
    """(K, 2, 14) -> (K, latent): the VAE encoder's mean (torch, off the event loop)."""
    return np.asarray(encode_means(load_bundle(bundle_path).vae, windows.astype(np.float32)))


class DemonstrationHost(Protocol):
    """What a take uses of the service (`TeleopService` is one; it builds its session, `service.demonstrations`)."""

    description: RobotDescription
    arm: ArmView
    taps: Taps
    recordings: RecordingManager
    active: ActiveModel | None
    mode: str  # "teleop" | "demonstration"

    def command_direct(self, q: np.ndarray, source: str = "demonstration") -> bool: ...

    def emit(self, kind: str, detail: str | None = None, **extra: Any) -> None: ...  # from any thread


class DemonstrationSession:
    """Plays takes on a service and keeps or discards them. One take at a time.

    `state`: "idle" | "playing" | "review" (a finished take waits for keep or discard). `message` says what
    happens, for the console.
    """

    def __init__(self, service: DemonstrationHost, *, command_rate_hz: float = COMMAND_RATE_HZ, tail_s: float = TAIL_S) -> None:
        self.service = service
        self.command_rate_hz = command_rate_hz
        self.tail_s = tail_s
        self.take: Take | None = None
        self.state = "idle"
        self.message = "pick an action and press play; mimic the robot with your right arm"
        self.kept: list[dict[str, Any]] = []
        self._count = 0

    # -- playing ----------------------------------------------------------------------------------------------
    def _tap(self, take: Take) -> Tap:
        def tap(topic: str, msg: dict[str, Any]) -> None:
            if topic == topics.OPERATOR_FRAME:
                take.frames.append(msg)
            elif topic == topics.ROBOT_TARGET and msg.get("source") == "demonstration":
                take.targets.append(msg)
                take.robot_t.append(msg["recv_t"])
                take.robot_q.append(msg["q"])
        return tap

    async def play(self, action: str | None = None, via_deg: list[list[float]] | None = None) -> Take:
        """Play one take (on the service's event loop): a named action, or the poses in `via_deg` (robot deg,
        start, end[, ...]; played there and back). Raises ValueError for a bad request."""
        if self.state == "playing":
            raise ValueError("a take is playing: wait for it to finish")
        if self.service.arm.estopped:
            raise ValueError("the e-stop is latched: reset before a demonstration")
        if action is not None:
            act = get_action(action)  # KeyError lists the valid names
            via = np.asarray(act.via_deg, dtype=float)
            name = act.name
        elif via_deg is not None:
            via = np.asarray(via_deg, dtype=float)
            if via.ndim != 2 or via.shape[1] != 7 or len(via) < 2:
                raise ValueError(f"via_deg must be at least 2 poses of 7 robot joint degrees, got shape {via.shape}")
            lo, hi = (np.rad2deg(b) for b in self.service.description.training_bounds())
            bad = np.argwhere((via < lo) | (via > hi))
            if len(bad):
                k, j = bad[0]
                raise ValueError(f"via_deg pose {k}: joint {j + 1} = {via[k, j]:.1f} deg is outside the training "
                                 f"range [{lo[j]:.0f}, {hi[j]:.0f}]")
            if not np.allclose(via[0], via[-1]):
                via = np.concatenate([via, via[:1]])  # there and back, like the dataset's actions
            name = "custom"
        else:
            raise ValueError("give an action name or via_deg poses")
        _, q_plan = plan_through(np.deg2rad(via), self.command_rate_hz)
        self._count += 1
        take = Take(self._count, name, via.tolist())
        self.take, self.state = take, "playing"
        self.message = f"take {take.number}: {name} playing - mimic the robot"
        service = self.service
        tap = self._tap(take)
        previous_mode = service.mode
        service.emit("demonstration", f"take {take.number}: {name} started", take=take.number, action=name)
        try:
            service.mode = "demonstration"  # from here on operator frames are only recorded
            await self._approach(q_plan[0])
            service.taps.add(tap)
            period = 1.0 / self.command_rate_hz
            start = time.perf_counter()
            n_tail = int(round(self.tail_s * self.command_rate_hz))
            schedule = np.concatenate([q_plan, np.repeat(q_plan[-1:], n_tail, axis=0)])
            for k, q in enumerate(schedule):
                delay = start + k * period - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                if service.arm.estopped:
                    raise RuntimeError("e-stop during the take")
                service.command_direct(q)
            take.finished = True
        except Exception as exc:
            take.error = f"{type(exc).__name__}: {exc}"
            self.state = "idle"
            self.message = f"take {take.number} failed: {take.error}"
            service.emit("error", f"demonstration take {take.number} failed: {take.error}")
            raise
        finally:
            service.mode = previous_mode
            service.taps.remove(tap)
        self.state = "review"
        self.message = (f"take {take.number}: {name} done ({len(take.frames)} operator frames): keep it, "
                        "or discard and redo")
        service.emit("demonstration", f"take {take.number}: {name} finished", take=take.number, action=name,
                     frames=len(take.frames))
        return take

    async def _approach(self, q_start: np.ndarray) -> None:
        """Bring the robot to the take's start pose first (through the filter) and settle there."""
        arm = self.service.arm
        q_now = np.asarray(arm.last_command if arm.last_command is not None else arm.measured["q"], dtype=float)
        if np.max(np.abs(q_now - q_start)) < 1e-3:
            return
        desc = self.service.description
        times, q = plan_joint_trajectory(q_now, q_start, np.asarray(desc.velocity_limits) * 0.8,
                                         np.asarray(desc.acceleration_limits) * 0.8)
        _, samples = resample(times, q, self.command_rate_hz)
        samples = np.concatenate([samples, np.repeat(samples[-1:], int(0.3 * self.command_rate_hz), axis=0)])
        start = time.perf_counter()
        for k, qk in enumerate(samples):
            delay = start + k / self.command_rate_hz - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            self.service.command_direct(qk)

    # -- keeping ----------------------------------------------------------------------------------------------
    def keep(self, name: str | None = None, kind: str = "demonstration") -> dict[str, Any]:
        """Pair, encode and store the take under review as a recording; returns its summary (id, pairs, lag).
        Slow (torch): call it off the event loop."""
        take = self.take
        if take is None or self.state != "review":
            raise ValueError("no finished take to keep: play one first")
        t, angles, windows = take.pairs()
        active = self.service.active
        if active is None:
            raise ValueError("no active model: its VAE encodes the robot windows")
        latent = encode_windows(active.path, windows)

        manager = self.service.recordings
        rec_name = name or manager.unused_name(f"demo-{take.action}")
        rec = manager.start(rec_name, kind, taps=False, robot_state=False,
                            extra_meta={"action": take.action, "via_deg": take.via_deg, "lag_s": take.lag_s,
                                        "take": take.number})
        # Log times: when each thing happened (the monotonic receive times mapped onto the wall clock).
        offset_ns = time.time_ns() - time.perf_counter_ns()
        t0 = take.robot_t[0]
        try:
            for f in take.frames:
                rec.add(topics.OPERATOR_FRAME, f, int(f["recv_t"] * 1e9) + offset_ns)
            for m in take.targets:
                rec.add(topics.ROBOT_TARGET, m, int(m["recv_t"] * 1e9) + offset_ns)
            for i in range(len(t)):
                rec.add(topics.DEMO_PAIR, {"t": float(t[i]), "angles": angles[i].tolist(),
                                           "window": windows[i].tolist(), "latent": latent[i].tolist(),
                                           "take": take.number, "action": take.action},
                        int((t0 + t[i]) * 1e9) + offset_ns)
        finally:
            info = manager.stop(rec.id)
        out = {"id": info["id"], "file": info["file"], "pairs": len(t), "lag_s": take.lag_s, "action": take.action,
               "frames": len(take.frames)}
        self.kept.append(out)
        self.state, self.take = "idle", None
        self.message = f"kept take {take.number}: {len(t)} pairs in {info['id']} (lag {take.lag_s:.2f} s)"
        self.service.emit("demonstration", self.message, recording=info["id"], pairs=len(t))
        return out

    def discard(self) -> None:
        """Drop the take under review: nothing is stored; play it again to redo it."""
        if self.take is None or self.state == "playing":
            raise ValueError("no finished take to discard")
        number = self.take.number
        self.take, self.state = None, "idle"
        self.message = f"discarded take {number}: play the action again to redo it"

