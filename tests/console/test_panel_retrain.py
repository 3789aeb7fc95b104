"""The panel's retraining on the service's side: the stored recordings it offers (name, kind, length, pairs) and
a retrain started on exactly the recordings picked."""

from __future__ import annotations

import numpy as np

from app.console.panel_actions import PanelActions
from app.console.protocol import Command
from app.learning.features import robot_features
from app.learning.pairs import write_demo_pairs


def _pairs_file(directory, rec_id: str, n: int, rng: np.random.Generator, lo, hi) -> None:
    q = rng.uniform(lo, hi, (n, 7))
    windows = np.stack([robot_features(q), robot_features(q)], axis=1)
    write_demo_pairs(directory / f"{rec_id}.mcap", rng.uniform(-20, 20, (n, 12)), windows)


def test_a_retrain_from_the_panel_trains_on_exactly_the_picked_recordings(rec_server):
    service = rec_server.service
    directory = service.settings.recordings_dir
    directory.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    lo, hi = service.description.training_bounds()
    ids = ["a-20260101T000000Z", "b-20260101T000001Z", "c-20260101T000002Z"]
    for rec_id, n in zip(ids, (80, 120, 40), strict=True):
        _pairs_file(directory, rec_id, n, rng, lo, hi)
    actions = PanelActions(service)
    actions.run(Command("toggle_recording", {"name": "session"}))  # a teleoperation recording
    session = actions.recording_id
    assert session is not None
    assert {c.id for c in actions.recording_choices()} == set(ids)  # one being written is not offered
    actions.run(Command("toggle_recording", {"name": "session"}))  # stopped: offered, newest first
    choices = {c.id: c for c in actions.recording_choices()}
    assert list(choices)[0] == session and set(choices) == {*ids, session}
    assert choices[ids[1]].pairs == 120 and choices[ids[1]].label == "b - kind unknown - 3.0 s - 120 pairs"
    teleop = choices[session]
    assert teleop.pairs == 0 and teleop.label.startswith("session - teleop - ") and teleop.label.endswith("no pairs")
    assert actions.state().recordings == tuple(actions.recording_choices())

    actions.run(Command("retrain", {"kind": "mapper", "recordings": [ids[2], ids[0]], "steps": 50, "auto": False}))
    assert actions.job_id is not None, list(actions.notifications)
    job = service.training.get(actions.job_id)
    try:
        assert [p.name for p in job.spec.recordings] == [f"{ids[2]}.mcap", f"{ids[0]}.mcap"]
        assert job.spec.kind == "mapper" and job.spec.steps == 50
    finally:
        service.training.cancel(job.id)

    first = actions.job_id
    actions.notifications.clear()
    actions.run(Command("retrain", {"kind": "mapper", "recordings": ["gone-20260101T000000Z"]}))
    assert actions.job_id == first and len(service.training.jobs) == 1  # nothing started
    assert [n.color for n in actions.notifications] == ["red"] and "gone" in actions.notifications[0].body


def test_the_panels_calibrate_uses_the_services_one_calibration_at_a_time(tmp_path):
    from app.teleop.build import build_service
    from tests.live import server_settings

    service = build_service(server_settings(tmp_path))  # not started: no loop, so no run is played
    actions = PanelActions(service)
    actions.run(Command("calibrate", {"operator": "ada"}))
    first = service.calibration.current
    assert first is not None and first.operator == "ada" and first.state == "idle"
    first.state = "playing"
    actions.run(Command("calibrate", {"operator": "bob"}))
    assert service.calibration.current is first  # refused while one runs
    assert [(n.title, n.color) for n in actions.notifications] == [("calibration", "yellow")]
    assert "calibration: " in actions.state().demo_md
