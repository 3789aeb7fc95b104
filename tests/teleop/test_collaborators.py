"""The builder (app/teleop/build.py) makes the service's collaborators as typed members, once, and the console and calibration use those same
objects; its taps swap whole and a failing tap never stops the others."""

from __future__ import annotations

import logging

import pytest

from app.console.panel_actions import PanelActions
from app.teleop.build import build_service
from app.teleop.calibration import Calibrations
from app.teleop.demonstration import DemonstrationSession
from app.teleop.operator_session import OperatorSession
from app.teleop.recordings import RecordingManager
from app.teleop.retrain import Retraining
from app.teleop.taps import Taps
from app.teleop.training import TrainingManager
from tests.live import server_settings


def test_the_builder_makes_each_workflow_once_and_its_users_share_it(tmp_path):
    service = build_service(server_settings(tmp_path))
    assert isinstance(service.demonstrations, DemonstrationSession) and service.demonstrations.service is service
    assert isinstance(service.recordings, RecordingManager) and service.recordings.service is service
    assert isinstance(service.training, TrainingManager)
    assert service.servo.on_target == service.on_target and service.servo.on_status == service.arm.update
    assert service.training._on_event == service.emit  # the manager's events reach the subscribers
    assert isinstance(service.operator_session, OperatorSession) and service.operator_session.slot is service.operator
    assert isinstance(service.taps, Taps)
    assert isinstance(service.retraining, Retraining) and service.retraining.service is service
    assert isinstance(service.calibration, Calibrations) and service.calibration.current is None
    actions = PanelActions(service)
    assert actions.demos is service.demonstrations and actions.recordings is service.recordings
    run = service.calibration.begin("someone")
    assert run.session is service.demonstrations and service.calibration.current is run and run.operator == "someone"
    run.state = "playing"
    with pytest.raises(ValueError, match="already running"):  # one run at a time
        service.calibration.begin("another")
    run.state = "failed"
    assert service.calibration.begin("another").operator == "another"
    assert service.loop is None  # not started: the console's actions hand nothing to a loop that is not there


def test_taps_swap_whole_and_a_failing_tap_is_logged_while_the_others_still_get_the_message(caplog):
    taps = Taps()
    got: list[tuple[str, dict]] = []

    def broken(topic: str, msg: dict) -> None:
        raise RuntimeError("disk full")

    taps.add(broken)
    taps.add(lambda topic, msg: got.append((topic, msg)))
    before = taps.active
    with caplog.at_level(logging.ERROR, logger="embody.service"):
        taps.publish("/events", {"kind": "x"})
    assert got == [("/events", {"kind": "x"})]
    assert "tap failed on /events" in caplog.text
    taps.remove(broken)
    assert len(taps.active) == 1 and len(before) == 2  # a new tuple: a reader holding the old one is unaffected
    taps.publish("/events", {"kind": "y"})
    assert got[-1] == ("/events", {"kind": "y"})
