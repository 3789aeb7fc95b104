"""The console's scene without a browser: the operator figure's mapping, the fast joint updates, the ghost, the
scene's own process and its rate, the panel's clicks as commands, and the actions that reach the service."""

from __future__ import annotations

import asyncio
import json
import time
from types import SimpleNamespace

import numpy as np
import pytest
import websockets

from app.console.human import ARM_JOINTS, POSITION, WXYZ, arm_joint_values, human_urdf_path
from app.console.protocol import Command, PanelState, RecordingChoice, SceneSnapshot
from app.operator.angles import ANGLE_NAMES
from tests.recording.bundles import ensure_bundle
from tests.teleop.helpers import frame, wave
from tests.waiting import wait_until


def test_example_robot_data_provides_the_human_figure():
    """example-robot-data is a dependency: the operator figure is always there."""
    path = human_urdf_path()
    assert path is not None and path.read_text().lstrip().startswith("<")


def test_the_figure_is_drawn_from_the_shipped_reduced_meshes_and_keeps_its_shape():
    """Every mesh of the figure comes from the package's decimated copies (a fraction of the triangles, the same
    extent), and the licence travels with them."""
    from app.console.human_meshes import FACES_PER_MESH, HUMAN_ASSET_DIR, STEMS, reduced_mesh
    from app.console.urdf_view import load_urdf

    path = human_urdf_path()
    loaded: list[str] = []

    def substitute(resolved):
        other = reduced_mesh(resolved)
        loaded.append(str(other or resolved))
        return other

    reduced = load_urdf(path, {"example-robot-data": path.parents[3]}, substitute=substitute)
    whole = load_urdf(path, {"example-robot-data": path.parents[3]})
    assert loaded and all(name.startswith(str(HUMAN_ASSET_DIR)) for name in loaded)
    assert {p.stem for p in (HUMAN_ASSET_DIR / "meshes").glob("*.stl")} == set(STEMS)
    assert "BSD 2-Clause" in (HUMAN_ASSET_DIR / "LICENSE").read_text()
    small, full = reduced.scene.geometry, whole.scene.geometry
    assert sum(len(g.faces) for g in small.values()) <= 1.05 * FACES_PER_MESH * len(small)
    assert sum(len(g.faces) for g in small.values()) < 0.25 * sum(len(g.faces) for g in full.values())
    for name, geometry in full.items():  # the same body parts, the same size within 5 mm
        assert np.allclose(small[name].bounds, geometry.bounds, atol=0.005)
    assert reduced_mesh(path) is None  # a file with no reduced copy is loaded as it is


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


def test_the_figure_stands_where_the_workcell_keeps_the_arm_out():
    """One definition of the person's place: the figure the console draws stands on the workcell's floor, inside
    the operator keep-out box the safety filter holds the arm out of (the scene's world is the base frame
    raised by the table's height)."""
    import viser.transforms as tf

    from app.console.scene import TABLE_HEIGHT
    from app.console.urdf_view import load_urdf
    from app.robots.workcell import FLOOR_Z, OPERATOR_MAX, OPERATOR_MIN

    path = human_urdf_path()
    urdf = load_urdf(path, {"example-robot-data": path.parents[3]})
    world = tf.SE3.from_rotation_and_translation(tf.SO3(np.array(WXYZ)), np.array(POSITION)).as_matrix()
    base = np.array([(world @ urdf.get_transform(link, urdf.base_link))[:3, 3] for link in urdf.link_map])
    base[:, 2] -= TABLE_HEIGHT
    assert np.all(base >= np.array(OPERATOR_MIN)) and np.all(base <= np.array(OPERATOR_MAX))
    assert abs(base[:, 2].min() - FLOOR_Z) < 0.01  # its feet on the floor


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



@pytest.fixture(scope="module")
def scene():
    """The scene in this process (as the scene's process builds it), fed by hand."""
    from app.console.scene import Console, SceneFeed
    from app.robots.description import get_robot

    sent: list[Command] = []
    console = Console(SceneFeed(), 0, get_robot("gen3"), send=sent.append)
    console.sent = sent
    yield console
    console.stop()


def _console(tmp):
    from tests.live import run_server, server_settings

    ensure_bundle(tmp / "models")
    return run_server(server_settings(tmp, viser=True, viser_port=0))  # the scene's port from the OS


@pytest.fixture(scope="module")
def console_server(tmp_path_factory):
    with _console(tmp_path_factory.mktemp("console")) as live:
        assert live.app.state.console.wait_ready(90), "the scene's process did not start"
        yield live


@pytest.fixture
def own_console(tmp_path):
    """A console of its own, for a test that latches the e-stop, records or switches the model."""
    with _console(tmp_path) as live:
        assert live.app.state.console.wait_ready(90), "the scene's process did not start"
        yield live


def test_fast_joint_updates_match_the_urdf_kinematics(scene):
    import viser.transforms as tf

    view = scene.robot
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


def test_the_ghost_shows_only_where_the_safety_filter_changed_the_output(scene):
    q = np.deg2rad([0, 90, 0, -60, 0, -30, 0])
    scene.feed.snapshot = SceneSnapshot(time.perf_counter(), 1, q, q.copy(), np.zeros(12))
    assert scene.render_once()
    assert scene.ghost_frame.visible is False
    raw = q + np.array([0.3, 0, 0, 0, 0, 0, 0])
    scene.feed.snapshot = SceneSnapshot(time.perf_counter(), 2, q, raw, np.zeros(12))
    assert scene.render_once()
    assert scene.ghost_frame.visible is True
    np.testing.assert_allclose(scene.ghost.last, raw)
    before = scene.robot.updates
    assert not scene.render_once()  # the same snapshot again: no render, no scene write
    scene.feed.snapshot = SceneSnapshot(time.perf_counter(), 3, q, raw, np.zeros(12))
    assert scene.render_once() and scene.robot.updates == before  # a new one with the same pose: no write


def _click(handle) -> None:
    for callback in handle._impl.update_cb:
        callback(SimpleNamespace(client=None, target=handle))


def test_panel_clicks_become_commands_with_the_fields_values(scene):
    panel = scene.panel
    scene.sent.clear()
    _click(panel.estop)
    panel.rec_name.value, panel.rec_kind.value = "take-a", "demonstration"
    _click(panel.rec_btn)
    panel.apply(PanelState(recordings=(RecordingChoice("r1", "r1 - demonstration - 9.0 s - 360 pairs", 360),
                                       RecordingChoice("r2", "r2 - calibration - 4.0 s - 160 pairs", 160))))
    panel.train_recs["r1"].value = panel.train_recs["r2"].value = True
    panel.train_steps.value, panel.auto.value = 300, True
    _click(panel.train_btn)
    _click(panel.custom_btn)
    assert scene.sent[0] == Command("estop", {})
    assert scene.sent[1] == Command("toggle_recording", {"name": "take-a", "kind": "demonstration"})
    assert scene.sent[2] == Command("retrain", {"kind": "mapper", "recordings": ["r1", "r2"], "steps": 300,
                                                "auto": True})
    assert scene.sent[3].name == "play_custom" and scene.sent[3].args["poses"] == panel.custom.value


def test_the_retraining_folder_lists_the_stored_recordings_and_keeps_the_ticks_of_those_still_there(scene):
    panel = scene.panel
    demo = RecordingChoice("demo-a", "demo-a - demonstration - 9.0 s - 360 pairs", 360)
    teleop = RecordingChoice("session", "session - teleop - 30.0 s - no pairs", 0)
    calib = RecordingChoice("calib-b", "calib-b - calibration - 4.0 s - 160 pairs", 160)
    panel.apply(PanelState(recordings=(demo, teleop)))
    assert [(rid, box.label, box.disabled) for rid, box in panel.train_recs.items()] == [
        ("demo-a", demo.label, False), ("session", teleop.label, True)]  # no pairs: nothing to train on
    assert panel.train_recs_md.content.startswith("tick")
    panel.train_recs["demo-a"].value = True
    old = panel.train_recs["demo-a"]
    panel.apply(PanelState(recordings=(calib, demo, teleop)))  # a new recording (newest first)
    assert list(panel.train_recs) == ["calib-b", "demo-a", "session"] and panel.train_recs["demo-a"] is not old
    assert panel.picked() == ["demo-a"]
    panel.apply(PanelState(recordings=(calib, demo, teleop)))  # unchanged: the same checkboxes
    assert panel.train_recs["demo-a"].value is True and panel.picked() == ["demo-a"]
    panel.apply(PanelState(recordings=(calib,)))  # deleted ones go, with their ticks
    assert list(panel.train_recs) == ["calib-b"] and panel.picked() == []
    panel.apply(PanelState(recordings=()))
    assert panel.train_recs == {} and panel.train_recs_md.content.startswith("no stored recordings")


def test_the_panel_shows_the_state_it_is_sent(scene):
    panel = scene.panel
    panel.apply(PanelState(status_md="**E-STOP LATCHED**", model_ids=("a", "b"), rec_label="Stop recording",
                           keep_disabled=False, train_md="job `x`", latency_md="p50 90 us", latency=[90, 95, 91]))
    assert panel.status.content == "**E-STOP LATCHED**"
    assert tuple(panel.model_choice.options) == ("a", "b")
    assert panel.rec_btn.label == "Stop recording" and panel.keep_btn.disabled is False
    assert panel.train_md.content == "job `x`" and panel.latency_md.content == "p50 90 us"


def test_the_scene_runs_in_its_own_process_and_renders_at_its_own_rate(console_server):
    import os

    host = console_server.app.state.console
    assert host.process.poll() is None and host.process.pid != os.getpid()

    async def stream(n: int, rate: float) -> None:
        async with websockets.connect(console_server.operator_url) as op:
            await op.recv()
            t0 = time.perf_counter()
            for seq in range(n):
                await asyncio.sleep(max(0.0, t0 + seq / rate - time.perf_counter()))
                await op.send(frame(seq, wave(seq, rate)))

    wait_until(lambda: host.last_stats is not None, what="the scene's first stats report")
    before = host.last_stats
    sent0 = host.sent["snapshots"]
    asyncio.run(stream(600, 200.0))  # 3 s at 200 Hz
    for _ in range(2):  # the scene reports once a second: the second report after the stream covers its end
        last = host.last_stats
        wait_until(lambda last=last: host.last_stats is not last, what="a stats report after the stream")
    after = host.last_stats
    assert before is not None and after is not None
    rendered = after.frames - before.frames
    snapshots = host.sent["snapshots"] - sent0
    assert 60 <= snapshots <= 110, snapshots  # 30 Hz over 3 s, not the 200 Hz input
    assert rendered >= 0.8 * snapshots, (rendered, snapshots)
    assert after.robot_updates - before.robot_updates <= rendered + 1
    # its own CPU per render, within the render's wall time; the lag behind the target, measured and ordered.
    # How cheap and how close they are is a benchmark's figure (bench/bench_console.py), not this test's.
    assert 0.0 < after.cpu_ms <= after.mean_ms + 0.5, after
    assert 0.0 <= after.lag_ms_p50 <= after.lag_ms_max, after


def test_health_reports_the_scene_its_port_and_its_rate(console_server):
    import httpx

    health = httpx.get(console_server.http_url + "/api/health").json()
    assert health["viser_port"] == console_server.app.state.console.port != 0
    assert health["scene_path"] == "/scene/"
    assert set(health["scene"]) >= {"rate_hz", "lag_ms_p50", "lag_ms_max", "frames"}
    page = httpx.get(console_server.http_url + "/")
    assert page.status_code == 200 and "/static/app.js" in page.text
    for asset in ("/static/app.js", "/static/style.css"):
        text = httpx.get(console_server.http_url + asset).text
        assert "http://" not in text.replace("location.protocol", "") and "https://" not in text
    assert json.dumps(health)  # serialisable


def test_estop_and_reset_commands_reach_the_service_through_its_loop(own_console):
    host = own_console.app.state.console
    service = own_console.service
    host.actions.run(Command("estop"))
    wait_until(lambda: service.arm.status.estopped, what="the e-stop latched in the servo loop")
    assert any(e["kind"] == "estop" for e in service.live.events)
    assert "E-STOP LATCHED" in host.actions.state().status_md
    host.actions.run(Command("reset"))
    wait_until(lambda: not service.arm.status.estopped, what="the e-stop reset in the servo loop")
    st = host.actions.state()
    assert "running" in st.status_md or "holding" in st.status_md


def test_a_bad_command_is_a_notification_not_a_failure(console_server):
    actions = console_server.app.state.console.actions
    actions.notifications.clear()
    actions.run(Command("format_disk"))
    actions.run(Command("play_custom", {"poses": "0,90,0,-60,0,-30,0; 1,2,3"}))
    notes = list(actions.notifications)
    assert "unknown command" in notes[0].body and notes[0].color == "red"
    assert "pose 2 has 3 values" in notes[1].body


def test_console_records_a_session_with_a_name_and_stops_it(own_console):
    actions = own_console.app.state.console.actions
    actions.run(Command("toggle_recording", {"name": "from-console", "kind": "teleop"}))
    assert actions.recording_id and actions.recording_id.startswith("from-console-")
    st = actions.state()
    assert st.rec_label == "Stop recording" and "recording" in st.rec_md
    rec_id = actions.recording_id
    actions.run(Command("toggle_recording", {"name": "from-console"}))
    assert actions.recording_id is None and rec_id not in actions.recordings.active
    summary = actions.recordings.store.summary(rec_id)
    assert summary["complete"] and summary["kind"] == "teleop"
    actions.run(Command("toggle_recording", {"name": "from-console"}))  # the same name: a new, suffixed one
    assert actions.recording_id.startswith("from-console-2-")
    actions.run(Command("toggle_recording", {"name": "from-console"}))


@pytest.mark.timeout(240)
def test_console_retrain_auto_activates_a_better_model_and_rolls_back(own_console):
    """Demonstration pairs of a different operator (profile 3), a retrain from the panel with auto-activation:
    the new bundle becomes active only because its held-out error is lower; one click rolls back."""
    from app.console.panel_actions import better
    from app.learning.features import robot_features
    from app.learning.pairs import write_demo_pairs
    from app.operator.profiles import get_profile

    actions, service = own_console.app.state.console.actions, own_console.service
    base_id = service.active.id
    rng = np.random.default_rng(7)
    lo, hi = service.description.training_bounds()
    q = rng.uniform(lo, hi, (600, 7))
    angles = get_profile(3).pose(q)
    windows = np.stack([robot_features(q), robot_features(q)], axis=1)
    write_demo_pairs(service.settings.recordings_dir / "p3pairs-20260101T000000Z.mcap", angles, windows)

    actions.run(Command("retrain", {"kind": "mapper", "recordings": ["p3pairs-20260101T000000Z"], "steps": 300,
                                    "auto": True}))
    assert actions.job_id is not None
    job = service.training.get(actions.job_id)

    def retrained() -> bool:
        actions.state()  # the feeder thread words the state too; this call drives it here as well
        return job.state in ("failed", "cancelled") or (job.state != "running" and service.active.id != base_id)

    wait_until(retrained, 200, interval=0.5, what="the retrain to end and its bundle to be activated")
    assert job.state == "succeeded", job.error
    is_better, why = better(job.metrics)
    assert is_better, why
    assert service.active.id == job.bundle_id, "auto-activation did not happen"
    st = actions.state()
    assert "->" in st.train_md and job.bundle_id in st.train_md
    actions.run(Command("rollback"))
    wait_until(lambda: service.active.id == base_id, 30, interval=0.1, what="the rollback")


def test_custom_poses_are_parsed_or_refused_with_the_reason():
    from app.console.panel_actions import parse_poses

    assert parse_poses("0,90,0,-60,0,-30,0; 30 100 0 -80 0 -30 0") == [
        [0, 90, 0, -60, 0, -30, 0], [30, 100, 0, -80, 0, -30, 0]]
    with pytest.raises(ValueError, match="pose 2 has 6 values"):
        parse_poses("0,90,0,-60,0,-30,0; 1,2,3,4,5,6")
    with pytest.raises(ValueError, match="start and an end"):
        parse_poses("0,90,0,-60,0,-30,0")
    with pytest.raises(ValueError, match="pose 1"):
        parse_poses("a,b; 1,2,3,4,5,6,7")


def test_reducing_the_figure_needs_a_source_folder(capsys, tmp_path):
    from app.console.human_meshes import main

    assert main([str(tmp_path / "nowhere")]) == 2
    assert capsys.readouterr().err.strip().startswith("usage: python -m app.console.human_meshes")
