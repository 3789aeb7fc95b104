"""The console draws the measured arm, a ghost of the command where they differ, and primitives on request."""

from __future__ import annotations

import numpy as np
import pytest

from app.console.protocol import SceneSnapshot
from app.teleop.live_state import Snapshot
from tests.live import run_server, server_settings
from tests.recording.bundles import ensure_bundle


def _mesh_files(view) -> list[str]:
    return [v.geometry.mesh.filename for link in view._urdf.robot.links for v in link.visuals
            if v.geometry.mesh is not None]


@pytest.fixture
def scene_factory():
    from app.console.scene import Console, SceneFeed
    from app.robots.description import get_robot

    made = []

    def make(visual: str = "mesh"):
        console = Console(SceneFeed(), 0, get_robot("gen3"), visual=visual)  # port 0: from the OS
        made.append(console)
        return console

    yield make
    for console in made:
        console.stop()


def test_measured_arm_with_the_command_as_a_ghost_when_they_differ(scene_factory):
    console = scene_factory()
    feed = console.feed
    q = np.deg2rad([0, 90, 0, -60, 0, -30, 0])
    feed.snapshot = SceneSnapshot(1.0, 1, q, q.copy(), np.zeros(12), q_measured=q.copy())
    console.render_once()
    assert console.command_frame.visible is False
    assert console.command is None and console.ghost is None  # no ghost's meshes in the scene until one shows
    np.testing.assert_allclose(console.robot.last, q)
    lagging = q - np.array([0.0, 0.05, 0, 0, 0, 0, 0])
    feed.snapshot = SceneSnapshot(1.1, 2, q, q.copy(), np.zeros(12), q_measured=lagging)
    console.render_once()
    assert console.command_frame.visible is True
    np.testing.assert_allclose(console.robot.last, lagging)  # the arm is drawn where it is...
    np.testing.assert_allclose(console.command.last, q)  # ...its command as the ghost
    assert console.ghost is None  # the safety filter's ghost still never shown, still not sent
    feed.snapshot = SceneSnapshot(1.2, 3, q, q.copy(), np.zeros(12))  # no measurement
    console.render_once()
    assert console.command_frame.visible is False
    np.testing.assert_allclose(console.robot.last, q)
    meshes = _mesh_files(console.robot)  # Kinova's meshes by default, the command ghost too
    assert len(meshes) == 8 and _mesh_files(console.command) == meshes


def test_the_feeder_sends_the_physics_arms_measurement(tmp_path):
    ensure_bundle(tmp_path / "models")
    settings = server_settings(tmp_path, viser=True, viser_port=0, driver="mujoco")
    with run_server(settings) as live:
        host = live.app.state.console
        assert host.wait_ready(90)
        sent = []
        host._send = lambda message, kind: sent.append(message)  # what the feeder would pipe
        q = np.deg2rad([0, 90, 0, -60, 0, -30, 0])
        live.service.live.snapshot = Snapshot(t=1.0, seq=99, angles=np.zeros(12), q=q, q_raw=q, q_measured=q - 0.01)
        host._feed_snapshot(None)
    snaps = [m for m in sent if isinstance(m, SceneSnapshot) and m.seq == 99]  # ours, and the feeder's own
    assert snaps
    for snap in snaps:
        np.testing.assert_allclose(snap.q_measured, q - 0.01)


def test_robot_visual_primitive_draws_cylinders(tmp_path, scene_factory):
    console = scene_factory("primitive")
    meshes = _mesh_files(console.robot)
    urdf = console.robot._urdf
    assert meshes == []
    kinds = {type(v.geometry.cylinder).__name__ for link in urdf.robot.links for v in link.visuals
             if v.geometry.cylinder is not None}
    assert kinds == {"Cylinder"}
    ensure_bundle(tmp_path / "models")  # and the service hands the setting to the scene's process
    with run_server(server_settings(tmp_path, viser=True, viser_port=0, robot_visual="primitive")) as live:
        args = live.app.state.console.process.args
    assert args[args.index("--visual") + 1] == "primitive"
