"""The console as the web process sees it: the scene's process, and one feeder thread that talks to it.

`ConsoleHost(service, port)` starts `python -m app.console.scene_process` (a fresh interpreter: none of this
process's threads or locks, and unlike multiprocessing's `spawn` it never re-runs the caller's main script),
connected by a socket pair wrapped as a `multiprocessing` connection, and one daemon thread here that, at
`FEED_HZ`, takes `service.live.snapshot` (one reference replaced per target) and sends it when it changed, the
trail at `TRAIL_HZ` and the panel's `PanelState` at `PANEL_HZ`; between ticks it waits on the pipe for the
scene's commands and runs them (`PanelActions`). The scene's Viser server, its serialisation, its browsers and
its GUI callbacks run in the other interpreter; browsers reach it through the app's `/scene/`
(app/api/routes/scene_proxy.py). `service.console_port` is set once the scene answers `Ready`, and
`service.scene_stats` follows the scene's `SceneStats` (render rate, lag behind the target, as `public()`).
"""

from __future__ import annotations

import importlib.util
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from app.console.panel_actions import PanelActions
from app.console.protocol import (
    FEED_HZ,
    PANEL_HZ,
    TRAIL_HZ,
    Command,
    Ready,
    SceneSnapshot,
    SceneStats,
    Stop,
    Trail,
    Workcell,
)
from app.console.scene_secret import SECRET_ENV, SECRET_HEADER, new_secret
from app.core.paths import ROOT
from app.teleop.service import TeleopService

log = logging.getLogger("embody.console")

TRAIL_POINTS = 300
STOP_TIMEOUT_S = 5.0


class ConsoleHost:
    def __init__(self, service: TeleopService, port: int) -> None:
        self.service = service
        self.actions = PanelActions(service)
        self.port: int | None = None
        self.ready = threading.Event()
        self.last_stats: SceneStats | None = None
        self.sent = {"snapshots": 0, "trails": 0, "panels": 0, "workcells": 0, "notifications": 0, "downloads": 0}
        ours, theirs = socket.socketpair()
        args = [sys.executable, "-m", "app.console.scene_process", "--fd", str(theirs.fileno()), "--robot",
                service.settings.robot, "--port", str(port), "--visual", service.settings.robot_visual]
        # Viser's port answers only requests that carry this secret (app/console/scene_secret.py)
        secret = new_secret()
        self._scene_headers = {SECRET_HEADER: secret}
        with theirs:
            self.process = subprocess.Popen(args, pass_fds=[theirs.fileno()], cwd=ROOT,
                                            env={**os.environ, SECRET_ENV: secret})
        self._conn = Connection(ours.detach())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="console-feeder")
        self._thread.start()

    def wait_ready(self, timeout: float = 60.0) -> bool:
        return self.ready.wait(timeout)

    def stats(self) -> dict[str, Any]:
        """The scene's last report (rate, render cost, lag behind the target); {} before the first one."""
        return {} if self.last_stats is None else self.last_stats.public()

    # -- the feeder thread ------------------------------------------------------------------------------------
    def _receive(self, message: Any) -> None:
        if isinstance(message, Command):
            self.actions.run(message)
            while self.actions.downloads:  # an export's file: to its browser at once
                self._send(self.actions.downloads.popleft(), "downloads")
        elif isinstance(message, SceneStats):
            self.last_stats = message
            self.service.scene_stats = message.public()
        elif isinstance(message, Ready):
            self.port = message.port
            self.service.scene_headers = self._scene_headers
            self.service.console_port = message.port
            self.ready.set()
            log.info("scene ready at /scene/ (Viser on 127.0.0.1:%d, which answers only the service)", message.port)

    def _send(self, message: Any, kind: str) -> None:
        self._conn.send(message)
        self.sent[kind] += 1

    def _feed_snapshot(self, last_seq: int | None) -> int | None:
        snap = self.service.live.snapshot
        if snap.seq == last_seq or snap.q is None:
            return last_seq
        self._send(SceneSnapshot(snap.t, snap.seq, snap.q, snap.q_raw, snap.angles, snap.tool_xyz,
                                 tuple(snap.safety), snap.q_measured), "snapshots")
        return snap.seq

    def _feed_trail(self, last: tuple[int, int]) -> tuple[int, int]:
        trail = self.service.live.trail
        if not trail:
            return last
        key = (len(trail), id(trail[-1]))
        if key != last:
            points = np.asarray(list(trail)[-TRAIL_POINTS:], dtype=np.float32)
            self._send(Trail(points), "trails")
        return key

    def _run(self) -> None:
        period = 1.0 / FEED_HZ
        next_feed = next_trail = next_panel = time.perf_counter()
        last_seq: int | None = None
        last_trail = (0, 0)
        workcell: Any = None
        try:
            while not self._stop.is_set():
                timeout = max(0.0, next_feed - time.perf_counter())
                if self._conn.poll(timeout):
                    self._receive(self._conn.recv())
                    continue
                now = time.perf_counter()
                next_feed += period
                if next_feed < now:  # fell behind (a loaded CPU): skip ahead instead of bursting
                    next_feed = now + period
                if not self.ready.is_set():
                    continue
                last_seq = self._feed_snapshot(last_seq)
                if now >= next_trail:
                    next_trail = now + 1.0 / TRAIL_HZ
                    last_trail = self._feed_trail(last_trail)
                if now >= next_panel:
                    next_panel = now + 1.0 / PANEL_HZ
                    self._send(self.actions.state(), "panels")
                    if self.service.scene is not workcell:
                        workcell = self.service.scene
                        self._send(Workcell(workcell), "workcells")
                    while self.actions.notifications:
                        self._send(self.actions.notifications.popleft(), "notifications")
                    while self.actions.downloads:
                        self._send(self.actions.downloads.popleft(), "downloads")
        except (EOFError, OSError, BrokenPipeError) as exc:
            if not self._stop.is_set():
                log.warning("the scene's process went away (%s): the service goes on without it", exc)
        except Exception:  # noqa: BLE001 - the console must never take the service down
            log.exception("console feeder failed; the service goes on without the scene")
        finally:
            self.service.console_port = None
            self.ready.clear()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        try:
            self._conn.send(Stop())
        except (OSError, EOFError, BrokenPipeError):
            pass
        try:
            self.process.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.terminate()
            self.process.wait(2)
        self._conn.close()
        self.actions.stop()


def start_console(service: TeleopService, port: int) -> ConsoleHost:
    """Start the scene's process for a running service (the app's lifespan calls this); ModuleNotFoundError
    here, not in the other process, when Viser is not installed."""
    if importlib.util.find_spec("viser") is None:
        raise ModuleNotFoundError("viser is not installed: no scene")
    return ConsoleHost(service, port)
