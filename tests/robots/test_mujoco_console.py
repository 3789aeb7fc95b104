"""The console draws the measured arm, a ghost of the command where they differ, and primitives on request."""

from __future__ import annotations

import numpy as np

from app.robots.mujoco_sim import MujocoGen3
from app.teleop.live_state import Snapshot
from tests.live import run_server, server_settings
from tests.recording.bundles import ensure_bundle


def _mesh_files(view) -> list[str]:
    return [v.geometry.mesh.filename for link in view._urdf.robot.links for v in link.visuals
            if v.geometry.mesh is not None]


def test_measured_arm_with_the_command_as_a_ghost_when_they_differ(tmp_path, gen3):
    ensure_bundle(tmp_path / "models")
    settings = server_settings(tmp_path, viser=True, viser_port=0)
    with run_server(settings, driver=MujocoGen3()) as live:
        console = live.app.state.console
        snap_live = live.service.live
        q = np.deg2rad([0, 90, 0, -60, 0, -30, 0])
        keep = snap_live.snapshot
        try:
            snap_live.snapshot = Snapshot(t=1.0, seq=1, angles=np.zeros(12), q=q, q_raw=q.copy(), q_measured=q.copy())
            console.render_once()
            assert console.command_frame.visible is False
            np.testing.assert_allclose(console.robot.last, q)
            lagging = q - np.array([0.0, 0.05, 0, 0, 0, 0, 0])
            snap_live.snapshot = Snapshot(t=1.1, seq=2, angles=np.zeros(12), q=q, q_raw=q.copy(), q_measured=lagging)
            console.render_once()
            assert console.command_frame.visible is True
            np.testing.assert_allclose(console.robot.last, lagging)  # the arm is drawn where it is...
            np.testing.assert_allclose(console.command.last, q)  # ...its command as the ghost
            snap_live.snapshot = Snapshot(t=1.2, seq=3, angles=np.zeros(12), q=q, q_raw=q.copy())  # no measurement
            console.render_once()
            assert console.command_frame.visible is False
            np.testing.assert_allclose(console.robot.last, q)
        finally:
            snap_live.snapshot = keep
        meshes = _mesh_files(console.robot)  # Kinova's meshes by default, the command ghost too
        assert len(meshes) == 8 and _mesh_files(console.command) == meshes


def test_robot_visual_primitive_draws_cylinders(tmp_path):
    ensure_bundle(tmp_path / "models")
    settings = server_settings(tmp_path, viser=True, viser_port=0, robot_visual="primitive")
    with run_server(settings) as live:
        console = live.app.state.console
        meshes = _mesh_files(console.robot)
        urdf = console.robot._urdf
    assert meshes == []
    kinds = {type(v.geometry.cylinder).__name__ for link in urdf.robot.links for v in link.visuals
             if v.geometry.cylinder is not None}
    assert kinds == {"Cylinder"}
