"""The console's scene without a browser: the operator figure's mapping, the fast joint updates, the ghost, the
steady render rate, and the GUI actions that reach the service."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest
import websockets

from app.console.human import ARM_JOINTS, POSITION, WXYZ, arm_joint_values, human_urdf_path
from app.operator.angles import ANGLE_NAMES
from app.teleop.live_state import Snapshot
from tests.recording.bundles import ensure_bundle
from tests.teleop.helpers import frame, wave


def test_example_robot_data_provides_the_human_figure():
    """example-robot-data is a dependency: the operator figure is always there."""
    path = human_urdf_path()
    assert path is not None and path.read_text().lstrip().startswith("<")


def _angles(**named: float) -> np.ndarray:
    a = np.zeros(12)
    for k, v in named.items():
        a[ANGLE_NAMES.index(k)] = v
    return a


def _hand_in_world(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(right hand, right shoulder) positions in the scene frame for these operator angles."""
    import viser.transforms as tf

    from app.console.urdf_view import load_urdf

    path = human_urdf_path()
    urdf = load_urdf(path, {"example-robot-data": path.parents[3]})
    cfg = np.zeros(len(urdf.actuated_joint_names))
    for name, value in zip(ARM_JOINTS, arm_joint_values(angles), strict=True):
        cfg[list(urdf.actuated_joint_names).index(name)] = value
    urdf.update_cfg(cfg)
    world = tf.SE3.from_rotation_and_translation(tf.SO3(np.array(WXYZ)), np.array(POSITION)).as_matrix()
    hand_link = urdf.joint_map["right_wrist_X"].child
    shoulder_link = urdf.joint_map["right_shoulder_Y"].child
    hand = (world @ urdf.get_transform(hand_link, urdf.base_link))[:3, 3]
    shoulder = (world @ urdf.get_transform(shoulder_link, urdf.base_link))[:3, 3]
    return hand, shoulder


def test_the_figure_stands_upright_and_its_arm_hangs_at_zero_angles():
    hand, shoulder = _hand_in_world(np.zeros(12))
    assert 1.2 < shoulder[2] < 1.6  # a standing person's shoulder height (m)
    assert hand[2] < shoulder[2] - 0.4  # the arm hangs down
    assert shoulder[1] < POSITION[1]  # the right shoulder is on the person's right (-y when facing +x)


@pytest.mark.parametrize("angles, axis, sign", [
    (_angles(jRightShoulder_z=90.0), 0, +1),  # flexion: the hand goes forward (+x)
    (_angles(jRightShoulder_x=90.0), 1, -1),  # abduction: out to the person's right (-y)
    (_angles(jRightShoulder_z=90.0, jRightElbow_z=90.0), 2, +1),  # then elbow flexion: the hand comes up
])
def test_operator_angles_move_the_figures_right_arm_the_way_the_person_moves(angles, axis, sign):
    rest, shoulder = _hand_in_world(np.zeros(12))
    if axis == 2:
        rest, _ = _hand_in_world(_angles(jRightShoulder_z=90.0))
    moved, _ = _hand_in_world(angles)
    assert sign * (moved[axis] - rest[axis]) > 0.2, (rest, moved)


def test_the_mapping_table_drives_each_model_joint_from_the_documented_angles():
    v = arm_joint_values(_angles(jRightWrist_x=10.0, jRightElbow_y=20.0, jRightWrist_y=5.0, jRightT4Shoulder_z=4.0,
                                 jRightShoulder_z=30.0))
    got = dict(zip(ARM_JOINTS, np.rad2deg(v), strict=True))
    assert got["right_wrist_X"] == pytest.approx(-10.0)  # ulnar deviation against the model's -x axis
    assert got["right_elbow_Y"] == pytest.approx(25.0)  # pronation of forearm and wrist together
    assert got["right_shoulder_Z"] == pytest.approx(34.0)  # girdle flexion added to the shoulder's
    assert got["right_clavicle_joint_X"] == pytest.approx(0.0)


def _free_port() -> int:
    """A port the OS had free a moment ago (other console tests import it); servers here bind 0 instead."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _console(tmp):
    from tests.live import run_server, server_settings

    ensure_bundle(tmp / "models")
    return run_server(server_settings(tmp, viser=True, viser_port=0))  # the scene's port from the OS


@pytest.fixture(scope="module")
def console_server(tmp_path_factory):
    """One console for the tests that only read it or put back what they change."""
    with _console(tmp_path_factory.mktemp("console")) as live:
        yield live


@pytest.fixture
def own_console(tmp_path):
    """A console of its own, for a test that latches the e-stop, records or switches the model."""
    with _console(tmp_path) as live:
        yield live


def test_fast_joint_updates_match_the_urdf_kinematics(console_server):
    import viser.transforms as tf

    console = console_server.app.state.console
    view = console.robot
    q = np.array([0.3, 1.2, -0.4, -1.5, 0.8, -0.6, 0.2])
    view.set(q)
    urdf = view._urdf
    urdf.update_cfg(q)
    for i, name in enumerate(view.joints):
        joint = urdf.joint_map[name]
        transform = urdf.get_transform(joint.child, joint.parent)
        expected = tf.SO3.from_matrix(transform[:3, :3]).wxyz
        frame_handle = view._fast[i][0]
        got = np.asarray(frame_handle.wxyz)
        assert min(np.abs(got - expected).max(), np.abs(got + expected).max()) < 1e-9, name
        np.testing.assert_allclose(frame_handle.position, transform[:3, 3], atol=1e-9)  # placed, not at 0


def test_the_ghost_shows_only_where_the_safety_filter_changed_the_output(console_server):
    console = console_server.app.state.console
    live = console_server.service.live
    q = np.deg2rad([0, 90, 0, -60, 0, -30, 0])
    keep = live.snapshot
    try:
        live.snapshot = Snapshot(t=1.0, seq=1, angles=np.zeros(12), q=q, q_raw=q.copy())
        console.render_once()
        assert console.ghost_frame.visible is False
        live.snapshot = Snapshot(t=1.1, seq=2, angles=np.zeros(12), q=q, q_raw=q + np.array([0.3, 0, 0, 0, 0, 0, 0]))
        console.render_once()
        assert console.ghost_frame.visible is True
        np.testing.assert_allclose(console.ghost.last, q + np.array([0.3, 0, 0, 0, 0, 0, 0]))
        before = console.robot.updates
        console.render_once()  # nothing changed: no scene write
        assert console.robot.updates == before
    finally:
        live.snapshot = keep


def test_render_runs_at_a_steady_30_hz_whatever_the_frame_rate(console_server):
    console = console_server.app.state.console

    async def stream(n: int, rate: float) -> None:
        async with websockets.connect(console_server.operator_url) as op:
            await op.recv()
            t0 = time.perf_counter()
            for seq in range(n):
                await asyncio.sleep(max(0.0, t0 + seq / rate - time.perf_counter()))
                await op.send(frame(seq, wave(seq, rate)))

    f0, u0, t0 = console.frames_rendered, console.robot.updates, time.perf_counter()
    asyncio.run(stream(400, 200.0))  # 2 s at 200 Hz
    dt = time.perf_counter() - t0
    rate = (console.frames_rendered - f0) / dt
    updates = console.robot.updates - u0
    assert 24.0 <= rate <= 36.0, rate  # the render thread's own clock, not the 200 Hz input
    assert updates <= (console.frames_rendered - f0) + 1  # at most one robot write per rendered frame
    assert console.stats()["mean_ms"] < 15.0


def test_console_estop_and_reset_reach_the_service_through_its_loop(own_console):
    console = own_console.app.state.console
    service = own_console.service
    console.panel._on_loop(service.estop, "test")
    deadline = time.monotonic() + 3
    while not service.safety.estopped and time.monotonic() < deadline:
        time.sleep(0.02)
    assert service.safety.estopped
    assert any(e["kind"] == "estop" for e in service.live.events)
    console.panel._on_loop(service.reset)
    while service.safety.estopped and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not service.safety.estopped
    console.panel.refresh()  # the panel renders every state without raising
    assert "running" in console.panel.status.content or "holding" in console.panel.status.content


def test_health_reports_the_console_port_for_the_page(console_server):
    import httpx

    health = httpx.get(console_server.http_url + "/api/health").json()
    assert health["viser_port"] == console_server.app.state.console.port != 0
    assert health["scene_path"] == "/scene/"
    page = httpx.get(console_server.http_url + "/")
    assert page.status_code == 200 and "/static/app.js" in page.text
    for asset in ("/static/app.js", "/static/style.css"):
        text = httpx.get(console_server.http_url + asset).text
        assert "http://" not in text.replace("location.protocol", "") and "https://" not in text


def test_console_records_a_session_with_a_name_and_stops_it(own_console):
    console = own_console.app.state.console
    panel = console.panel
    panel.rec_name.value = "from-console"
    panel._toggle_recording()
    assert panel.recording_id and panel.recording_id.startswith("from-console-")
    panel.refresh()
    assert panel.rec_btn.label == "Stop recording" and "recording" in panel.rec_md.content
    rec_id = panel.recording_id
    panel._toggle_recording()
    assert panel.recording_id is None and rec_id not in panel.recordings.active
    summary = panel.recordings.store.summary(rec_id)
    assert summary["complete"] and summary["kind"] == "teleop"
    panel._toggle_recording()  # the same name again: a new, suffixed recording, the first one untouched
    assert panel.recording_id.startswith("from-console-2-")
    panel._toggle_recording()


@pytest.mark.timeout(240)
def test_console_retrain_auto_activates_a_better_model_and_rolls_back(own_console):
    """Demonstration pairs of a different operator (profile 3), a retrain from the panel with auto-activation:
    the new bundle becomes active only because its held-out error is lower; one click rolls back."""
    from app.learning.features import robot_features
    from app.learning.pairs import write_demo_pairs
    from app.operator.profiles import get_profile

    console = own_console.app.state.console
    panel, service = console.panel, own_console.service
    base_id = service.active.id
    rng = np.random.default_rng(7)
    lo, hi = service.description.training_bounds()
    q = rng.uniform(lo, hi, (600, 7))
    angles = get_profile(3).pose(q)
    windows = np.stack([robot_features(q), robot_features(q)], axis=1)
    write_demo_pairs(service.settings.recordings_dir / "p3pairs-20260101T000000Z.mcap", angles, windows)

    panel.train_recs.value = "p3pairs-20260101T000000Z"
    panel.train_steps.value = 300
    panel.auto.value = True
    panel._retrain()
    assert panel.job_id is not None
    job = service.training.get(panel.job_id)
    deadline = time.monotonic() + 200
    while time.monotonic() < deadline and not (job.state != "running" and service.active.id != base_id):
        panel.refresh()
        time.sleep(0.5)
        if job.state in ("failed", "cancelled"):
            break
    assert job.state == "succeeded", job.error
    better, why = panel.better(job.metrics)
    assert better, why
    assert service.active.id == job.bundle_id, "auto-activation did not happen"
    assert "->" in panel.train_md.content and job.bundle_id in panel.train_md.content
    panel._rollback()
    deadline = time.monotonic() + 30
    while service.active.id != base_id and time.monotonic() < deadline:
        time.sleep(0.1)
    assert service.active.id == base_id


def test_custom_poses_are_parsed_or_refused_with_the_reason():
    from app.console.panel import Panel

    assert Panel.parse_poses("0,90,0,-60,0,-30,0; 30 100 0 -80 0 -30 0") == [
        [0, 90, 0, -60, 0, -30, 0], [30, 100, 0, -80, 0, -30, 0]]
    with pytest.raises(ValueError, match="pose 2 has 6 values"):
        Panel.parse_poses("0,90,0,-60,0,-30,0; 1,2,3,4,5,6")
    with pytest.raises(ValueError, match="start and an end"):
        Panel.parse_poses("0,90,0,-60,0,-30,0")
    with pytest.raises(ValueError, match="pose 1"):
        Panel.parse_poses("a,b; 1,2,3,4,5,6,7")


def test_with_an_api_token_only_an_unlocked_browser_may_use_the_controls(console_server):
    """Beyond loopback the scene's controls need the token (the e-stop does not): a locked client's click does
    nothing, an unlocked one's runs."""
    from types import SimpleNamespace

    panel = console_server.app.state.console.panel
    ran: list[int] = []

    class Client:
        def __init__(self, cid: int) -> None:
            self.client_id = cid
            self.notes: list[str] = []

        def add_notification(self, title: str, *args, **kwargs) -> None:
            self.notes.append(title)

    callback = panel._guard(lambda: ran.append(1))
    locked, unlocked = Client(101), Client(102)
    keep = panel.token
    try:
        panel.token = "s3cret"
        panel._authorised.add(102)
        callback(SimpleNamespace(client=locked))
        assert ran == [] and locked.notes == ["locked"]
        callback(SimpleNamespace(client=unlocked))
        assert ran == [1]
        panel.token = None  # loopback: no token, every client may
        callback(SimpleNamespace(client=locked))
        assert ran == [1, 1]
    finally:
        panel.token = keep
        panel._authorised.discard(102)
