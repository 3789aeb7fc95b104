"""The operator console's scene: Viser, its 3D view and its GUI panel, in a process of its own.

Shows the Gen3 as the driver measures it (Kinova's meshes, or primitives with `--robot-visual primitive`), a
translucent blue ghost of the sent command whenever the measured arm differs from it, a translucent orange ghost
of the model's raw output whenever the safety filter changed it, the operator (example-robot-data's human, right
arm driven by the incoming angles) beside the robot, the tool's recent trail, the experiment's three targets
with their areas and the workcell.

`Console(feed, port, description)` starts the Viser server on loopback (the app proxies it at `/scene/`) and
one render thread. `feed` (a `SceneFeed`) holds what the service's process last sent (`app/console/host.py`
feeds it through a pipe at `FEED_HZ`, only when the target changed); the thread renders each new snapshot
once, as soon as it arrives, and writes a scene node only when its value changed; the trail and the panel
follow when theirs arrive. This process shares no interpreter with the web process or the servo loop, so
nothing here can delay a frame (`app/console/scene_process.py` runs it).
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from app.console.human import HumanView
from app.console.markers import Trail, add_targets
from app.console.panel import Panel
from app.console.protocol import FEED_HZ, PanelState, SceneSnapshot, SceneStats
from app.console.urdf_view import UrdfView, load_urdf
from app.console.workcell_view import WorkcellView
from app.robots import workcell

log = logging.getLogger("embody.console")

RENDER_HZ = FEED_HZ  # at most one render per snapshot the service's process sends
#: The ghost shows when the raw output and the sent target differ by more than this (rad) on some joint.
GHOST_THRESHOLD = 0.01
GHOST_COLOR = (1.0, 0.55, 0.1, 0.35)
#: The arm is drawn as measured; a translucent blue ghost shows the sent command when they differ by more than
#: this (rad) on some joint (servo lag, sag under gravity, a table in the way: the physics driver).
COMMAND_THRESHOLD = 0.01
COMMAND_COLOR = (0.25, 0.55, 1.0, 0.3)
#: Height of the arm's mounting plane above the floor (m): the workcell's floor, the one the operator stands on.
TABLE_HEIGHT = -workcell.FLOOR_Z
#: Side of the square stand drawn from the floor up to the mounting plane (m). The table itself, and whatever
#: else surrounds the arm, is the workcell's (`WorkcellView`), drawn at its true size and pose.
STAND_SIDE = 0.12
#: An overview from the arm's front left, across the arm to the operator standing on its right (-y).
CAMERA_POSITION = (2.35, 0.9, 1.8)
CAMERA_LOOK_AT = (0.1, -0.5, 1.0)


class SceneFeed:
    """What the service's process last sent; written by the pipe's reader, read by the render thread."""

    def __init__(self) -> None:
        self.snapshot: SceneSnapshot | None = None
        self.trail: np.ndarray | None = None
        self.panel: PanelState | None = None
        self.workcell: Any = None  # app.robots.workcell.Scene
        self.changed = threading.Event()


class Console:
    """The running scene; `stop()` ends the render thread and the Viser server."""

    def __init__(self, feed: SceneFeed, port: int, description: Any, send: Any = None,
                 visual: str = "mesh") -> None:
        import viser

        self.feed = feed
        # loopback only: beyond it the app proxies the scene at /scene/ under the API token. Viser prints a banner
        # with its own address whatever `verbose` says; that address answers only the service (the scene's
        # secret), so the banner would point a user at a port that refuses them: `embody serve` says where the
        # scene is, and this process logs its port.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=port, label="embody console", verbose=False)
        self.port = self.server.get_port()
        # The panel first: a new browser gets the scene's messages in creation order, so the E-STOP and the
        # controls arrive before the meshes and the page is usable while they load.
        self.panel = Panel(self.server, send or (lambda _command: None))
        scene = self.server.scene
        scene.set_up_direction("+z")
        # Viser's default lights without their cascaded shadow maps: a browser without a GPU (software WebGL)
        # renders every shadow cascade on the CPU, which delays the first frame and the panel with it.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5, position=(0.2, 0.3, 0.0))
        desc = description
        joints = list(desc.joint_names)
        # The arm stands at hip height, as in the lab, so the person beside it and the arm are seen at one scale;
        # a stand holds its mounting plane up and the workcell's table (drawn below /base) lies on it.
        # Everything in the robot's base frame (the arm, its ghost, the trail, the targets) hangs under /base.
        scene.add_box("/stand", dimensions=(STAND_SIDE, STAND_SIDE, TABLE_HEIGHT), color=(185, 175, 160),
                      position=(0.0, 0.0, TABLE_HEIGHT / 2))
        self.base_frame = scene.add_frame("/base", position=(0.0, 0.0, TABLE_HEIGHT), show_axes=False)
        self.robot_frame = scene.add_frame("/base/robot", show_axes=False)
        urdf_path = desc.visual_urdf(visual)
        self.robot = UrdfView(self.server, load_urdf(urdf_path), "/base/robot", joints)
        # The two ghosts are added to the scene the first time they show (`_ghost_view`): until then a browser
        # that connects is sent one arm's meshes, not three (their URDFs are loaded now, off the render path).
        self.ghost_frame = scene.add_frame("/base/ghost", show_axes=False, visible=False)
        self.command_frame = scene.add_frame("/base/command", show_axes=False, visible=False)
        self.ghost: UrdfView | None = None
        self.command: UrdfView | None = None
        self._ghost_urdfs = {"ghost": (load_urdf(urdf_path), GHOST_COLOR),
                             "command": (load_urdf(urdf_path), COMMAND_COLOR)}
        self._joints = joints
        scene.add_label("/base/robot/label", f"{desc.name} (measured)", position=(0.0, 0.0, 1.05))
        self.human: Any = None
        try:
            self.human = HumanView(self.server)
        except (FileNotFoundError, OSError, ValueError) as exc:
            log.warning("no operator figure: %s", exc)
        self.trail = Trail(self.server, "/base/trail")
        add_targets(self.server, "/base/targets")
        self.workcell = WorkcellView(self.server, self.panel)
        # From the front right: the robot in front, the operator beside it, both at a glance.
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT

        @self.server.on_client_connect
        def _(client: Any) -> None:  # every new browser starts from the same overview
            client.camera.position = CAMERA_POSITION
            client.camera.look_at = CAMERA_LOOK_AT
        self.robot.set(desc.start)
        self.frames_rendered = 0
        self.render_seconds = 0.0
        self.render_cpu_seconds = 0.0
        self._rendered_seq: int | None = None
        self._trail_shown: Any = None
        self._panel_shown: Any = None
        self._lags: deque[float] = deque(maxlen=300)
        self._times: deque[float] = deque(maxlen=int(4 * RENDER_HZ))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="console-render")
        self._thread.start()

    # -- the render loop --------------------------------------------------------------------------------------
    def render_once(self) -> bool:
        """Write the latest snapshot into the scene, once per snapshot; False when there was nothing new."""
        snap = self.feed.snapshot
        if snap is None or snap.seq == self._rendered_seq:
            return False
        self._rendered_seq = snap.seq
        if snap.q is not None:
            measured = snap.q if snap.q_measured is None else snap.q_measured
            self.robot.set(measured)
            show_command = (measured.shape == snap.q.shape
                            and float(np.max(np.abs(snap.q - measured))) > COMMAND_THRESHOLD)
            if show_command:
                self._ghost_view("command").set(snap.q)
            if self.command_frame.visible != show_command:
                self.command_frame.visible = show_command
            show_ghost = (snap.q_raw is not None and snap.q_raw.shape == snap.q.shape
                          and float(np.max(np.abs(snap.q_raw - snap.q))) > GHOST_THRESHOLD)
            if show_ghost:
                self._ghost_view("ghost").set(snap.q_raw)
            if self.ghost_frame.visible != show_ghost:
                self.ghost_frame.visible = show_ghost
        if self.human is not None and snap.angles is not None:
            self.human.set(snap.angles)
        now = time.perf_counter()
        if snap.t > 0:
            self._lags.append(now - snap.t)
        self._times.append(now)
        return True

    def _ghost_view(self, which: str) -> UrdfView:
        """The ghost `which` ("ghost": the model's raw output, "command": the sent command), added to the scene
        under its hidden frame on first use."""
        view = getattr(self, which)
        if view is None:
            urdf, color = self._ghost_urdfs.pop(which)
            view = UrdfView(self.server, urdf, f"/base/{which}", self._joints, color=color)
            setattr(self, which, view)
        return view

    def _side_panels(self) -> None:
        trail, panel, workcell = self.feed.trail, self.feed.panel, self.feed.workcell
        if workcell is not None:
            self.workcell.show(workcell)
        if trail is not None and trail is not self._trail_shown:
            self._trail_shown = trail
            self.trail.set(trail)
        if panel is not None and panel is not self._panel_shown:
            self._panel_shown = panel
            self.panel.apply(panel)

    def _run(self) -> None:
        period = 1.0 / RENDER_HZ
        while not self._stop.is_set():
            self.feed.changed.wait(0.25)
            self.feed.changed.clear()
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                rendered = self.render_once()
                self._side_panels()
            except Exception:  # noqa: BLE001 - a render error must not end the console
                log.exception("console render failed")
                rendered = False
            if rendered:
                self.frames_rendered += 1
                self.render_seconds += time.perf_counter() - t0
                self.render_cpu_seconds += time.thread_time() - c0
                # a burst of snapshots (a loaded machine catching up) is rendered at most at RENDER_HZ
                self._stop.wait(max(0.0, t0 + 0.5 * period - time.perf_counter()))

    def stats(self) -> SceneStats:
        """Render rate, cost and lag behind the target so far (for /api/health, the tests and the benchmark)."""
        n = max(1, self.frames_rendered)
        now = time.perf_counter()
        recent = [t for t in self._times if now - t <= 1.0]
        lags = np.asarray(self._lags) * 1e3 if self._lags else np.zeros(1)
        return SceneStats(self.frames_rendered, float(len(recent)), 1000.0 * self.render_seconds / n,
                          self.robot.updates, float(np.median(lags)), float(np.percentile(lags, 99)),
                          float(lags.max()), 1000.0 * self.render_cpu_seconds / n)

    def stop(self) -> None:
        self._stop.set()
        self.feed.changed.set()
        self._thread.join(timeout=2)
        self.server.stop()
