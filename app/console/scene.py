"""The operator console: a Viser scene and its GUI panel, rendered at a steady rate from the latest state.

Shows the Gen3 as the driver measures it (Kinova's meshes, or primitives with `--robot-visual primitive`), a
translucent blue ghost of the sent command whenever the measured arm differs from it, a translucent orange ghost
of the model's raw output whenever the safety filter changed it, the operator (example-robot-data's human, right
arm driven by the incoming angles) beside the robot, the tool's recent trail and the experiment's three targets
with their areas.

`start_console(service, port)` starts the Viser server (on the service's host) and one render thread. The
thread reads `service.live.snapshot` - one immutable reference the hot path replaces per frame - at
`RENDER_HZ`, never per incoming frame, and writes a scene node only when its value changed; the trail, the
panel and the plots refresh at lower rates. Nothing here ever blocks the control path.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from app.console.human import HumanView
from app.console.markers import Trail, add_targets
from app.console.panel import Panel
from app.console.urdf_view import UrdfView, load_urdf
from app.console.workcell_view import WorkcellView

log = logging.getLogger("embody.console")

RENDER_HZ = 30.0
TRAIL_HZ = 10.0
PANEL_HZ = 4.0
#: The ghost shows when the raw output and the sent target differ by more than this (rad) on some joint.
GHOST_THRESHOLD = 0.01
GHOST_COLOR = (1.0, 0.55, 0.1, 0.35)
#: The arm is drawn as measured; a translucent blue ghost shows the sent command when they differ by more than
#: this (rad) on some joint (servo lag, sag under gravity, a table in the way: the physics driver).
COMMAND_THRESHOLD = 0.01
COMMAND_COLOR = (0.25, 0.55, 1.0, 0.3)
#: Height of the table the arm stands on (m): its base at a standing person's hip.
TABLE_HEIGHT = 0.75
CAMERA_POSITION = (2.4, -0.9, 1.8)
CAMERA_LOOK_AT = (0.15, 0.5, 1.0)


class Console:
    """The running console; `stop()` ends the render thread and the Viser server."""

    def __init__(self, service: Any, port: int, host: str | None = None) -> None:
        import viser

        self.service = service
        host = host or "127.0.0.1"  # loopback only: beyond it the app proxies the scene at /scene/ with the token
        self.server = viser.ViserServer(host=host, port=port, label="embody console", verbose=False)
        self.port = self.server.get_port()
        service.console_port = self.port  # /api/health reports it; the page at / embeds the scene from it
        # The panel first: a new browser gets the scene's messages in creation order, so the E-STOP and the
        # controls arrive before the meshes and the page is usable while they load.
        self.panel = Panel(self.server, service)
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5, position=(0.2, 0.3, 0.0))
        desc = service.description
        joints = list(desc.joint_names)
        # The arm stands on a table, as in the lab, so the person beside it and the arm are seen at one scale.
        # Everything in the robot's base frame (the arm, its ghost, the trail, the targets) hangs under /base.
        scene.add_box("/table", dimensions=(0.5, 0.5, TABLE_HEIGHT), color=(185, 175, 160),
                      position=(0.05, 0.0, TABLE_HEIGHT / 2))
        self.base_frame = scene.add_frame("/base", position=(0.0, 0.0, TABLE_HEIGHT), show_axes=False)
        self.robot_frame = scene.add_frame("/base/robot", show_axes=False)
        urdf_path = desc.visual_urdf(service.settings.robot_visual)
        self.robot = UrdfView(self.server, load_urdf(urdf_path), "/base/robot", joints)
        self.ghost_frame = scene.add_frame("/base/ghost", show_axes=False, visible=False)
        self.ghost = UrdfView(self.server, load_urdf(urdf_path), "/base/ghost", joints, color=GHOST_COLOR)
        self.command_frame = scene.add_frame("/base/command", show_axes=False, visible=False)
        self.command = UrdfView(self.server, load_urdf(urdf_path), "/base/command", joints, color=COMMAND_COLOR)
        scene.add_label("/base/robot/label", f"{desc.name} (measured)", position=(0.0, 0.0, 1.05))
        self.human: Any = None
        try:
            self.human = HumanView(self.server)
        except (FileNotFoundError, OSError, ValueError) as exc:
            log.warning("no operator figure: %s", exc)
        self.trail = Trail(self.server, "/base/trail")
        add_targets(self.server, "/base/targets")
        self.workcell = WorkcellView(self.server, service, self.panel) if hasattr(service, "scene") else None
        # From the front right: the robot in front, the operator beside it, both at a glance.
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT

        @self.server.on_client_connect
        def _(client: Any) -> None:  # every new browser starts from the same overview
            client.camera.position = CAMERA_POSITION
            client.camera.look_at = CAMERA_LOOK_AT
        self.robot.set(desc.start if service.live.snapshot.q is None else service.live.snapshot.q)
        self.frames_rendered = 0
        self.render_seconds = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="console-render")
        self._thread.start()

    # -- the render loop --------------------------------------------------------------------------------------
    def render_once(self) -> None:
        """Write the latest snapshot into the scene (what the render thread does every tick)."""
        snap = self.service.live.snapshot
        if snap.q is not None:
            measured = snap.q if snap.q_measured is None else snap.q_measured
            self.robot.set(measured)
            show_command = (measured.shape == snap.q.shape
                            and float(np.max(np.abs(snap.q - measured))) > COMMAND_THRESHOLD)
            if show_command:
                self.command.set(snap.q)
            if self.command_frame.visible != show_command:
                self.command_frame.visible = show_command
            show_ghost = (snap.q_raw is not None and snap.q_raw.shape == snap.q.shape
                          and float(np.max(np.abs(snap.q_raw - snap.q))) > GHOST_THRESHOLD)
            if show_ghost:
                self.ghost.set(snap.q_raw)
            if self.ghost_frame.visible != show_ghost:
                self.ghost_frame.visible = show_ghost
        if self.human is not None and snap.angles is not None:
            self.human.set(snap.angles)

    def _run(self) -> None:
        period = 1.0 / RENDER_HZ
        next_tick = time.perf_counter()
        next_trail = next_panel = next_tick
        while not self._stop.is_set():
            now = time.perf_counter()
            try:
                self.render_once()
                if now >= next_trail:
                    next_trail = now + 1.0 / TRAIL_HZ
                    self.trail.set(self.service.live.trail)
                if now >= next_panel:
                    next_panel = now + 1.0 / PANEL_HZ
                    self.panel.refresh()
                    if self.workcell is not None:
                        self.workcell.refresh()
            except Exception:  # noqa: BLE001 - a render error must not end the console
                log.exception("console render failed")
            self.frames_rendered += 1
            self.render_seconds += time.perf_counter() - now
            next_tick += period
            delay = next_tick - time.perf_counter()
            if delay < -period:  # fell behind (a loaded CPU): skip ahead instead of bursting
                next_tick = time.perf_counter()
            elif delay > 0:
                self._stop.wait(delay)

    def stats(self) -> dict[str, float]:
        """Render rate and cost so far (for tests and the benchmark)."""
        n = max(1, self.frames_rendered)
        return {"frames": self.frames_rendered, "mean_ms": 1000.0 * self.render_seconds / n,
                "robot_updates": self.robot.updates}

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        try:
            self.panel.recordings.stop_all()
        except Exception:  # noqa: BLE001
            log.exception("closing recordings failed")
        self.server.stop()


def start_console(service: Any, port: int, host: str | None = None) -> Console:
    """Start the Viser console for a running service (the app's lifespan calls this)."""
    console = Console(service, port, host)
    log.info("console at http://%s:%d (proxied at /scene/)", host or "127.0.0.1", console.port)
    return console
