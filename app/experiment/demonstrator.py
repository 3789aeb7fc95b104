"""A simulated person mimicking the robot live, through the service: the operator of a demonstration take.

In a demonstration take the robot plays an action and the person copies it (app.teleop.demonstration). This
person watches the robot's commanded configuration on `/ws/robot`, one reaction lag late, and streams at their
sensor's rate the arm angles their profile shows for it (`profile.pose`: their gains, offsets, shoulder girdle
and trunk), after the profile's following response (two first-order stages of `response_s / 2` each), with its
per-person amplitude error, tremor and sensor noise, inside their arm's range. It is the live counterpart of
`OperatorProfile.mimic`, which does the same offline for the operator datasets.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from types import TracebackType
from typing import Any

import numpy as np

from app.operator.model import NEUTRAL_ROBOT_DEG, robot_to_human
from app.operator.profiles import OperatorProfile

CONNECT_TIMEOUT_S = 20.0


class LiveMimic:
    """Mimics the robot of a running `EmbeddedServer` in a thread of its own while the context is open."""

    def __init__(self, server: Any, profile: OperatorProfile, rng: np.random.Generator) -> None:
        self.server, self.profile, self.rng = server, profile, rng
        self.lag_s = max(0.05, profile.lag_s + profile.lag_jitter_s * rng.standard_normal())
        neutral_q = np.deg2rad(NEUTRAL_ROBOT_DEG)
        self._neutral = robot_to_human(neutral_q, profile.correspondence)
        self._scale = 1.0 + profile.amplitude_jitter * rng.standard_normal(12)
        self._phase = rng.uniform(0.0, 2.0 * np.pi, 12)
        self._seen: list[tuple[float, np.ndarray]] = [(0.0, np.asarray(server.service.description.start, float))]
        self.sent = 0
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name="live-mimic")

    def __enter__(self) -> LiveMimic:
        self._thread.start()
        # A person puts the suit on before the first take: no take may begin unwatched.
        if not self._connected.wait(timeout=CONNECT_TIMEOUT_S):
            self._stop.set()
            raise RuntimeError(f"the simulated operator did not connect: {self._error!r}")
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def aim(self, q: np.ndarray) -> np.ndarray:
        """The angles this person means to hold for robot configuration `q` (before response, tremor, noise)."""
        a = robot_to_human(np.asarray(q, float), self.profile.correspondence)
        return self._neutral + (a - self._neutral) * self._scale

    def _seen_at(self, t: float) -> np.ndarray:
        for ts, q in reversed(self._seen):
            if ts <= t:
                return q
        return self._seen[0][1]

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported by __enter__ or left for the take to notice
            self._error = exc

    async def _watch(self, robot: Any) -> None:
        while not self._stop.is_set():
            try:
                msg = json.loads(await asyncio.wait_for(robot.recv(), 0.2))
            except TimeoutError:
                continue
            if msg.get("type") == "target":
                self._seen.append((time.monotonic(), np.asarray(msg["q"], float)))
                if len(self._seen) > 4000:
                    del self._seen[1:2000]

    async def _main(self) -> None:
        import websockets

        p = self.profile
        dt = 1.0 / p.rate_hz
        k = dt / (p.response_s / 2.0 + dt)  # one first-order stage at the sensor's rate
        async with websockets.connect(self.server.robot_url) as robot, \
                websockets.connect(self.server.operator_url) as op:
            await op.recv()  # welcome
            watcher = asyncio.create_task(self._watch(robot))
            stage1 = stage2 = self.aim(self._seen[0][1])
            self._connected.set()
            t0 = time.monotonic()
            seq = 0
            try:
                while not self._stop.is_set():
                    now = time.monotonic()
                    target = self.aim(self._seen_at(now - self.lag_s))
                    stage1 = stage1 + k * (target - stage1)
                    stage2 = stage2 + k * (stage1 - stage2)
                    tremor = p.tremor_deg * np.sin(2.0 * np.pi * p.tremor_hz * (now - t0) + self._phase)
                    noisy = stage2 + tremor + p.noise_deg * self.rng.standard_normal(12)
                    angles = np.clip(p.saturate(noisy), p.range_low, p.range_high)
                    await op.send(json.dumps({"type": "frame", "seq": seq, "t": now - t0,
                                              "angles": [round(float(a), 4) for a in angles]}))
                    seq += 1
                    self.sent = seq
                    await asyncio.sleep(max(0.0, t0 + seq * dt - time.monotonic()))
            finally:
                watcher.cancel()
