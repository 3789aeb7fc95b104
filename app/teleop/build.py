"""Wiring the service: `build_service(settings)` makes `TeleopService` and every collaborator it works with, once.

The service class holds the domain state and the hot path; this module is the one place that decides what it
is made of. First what stands alone (the robot, the workcell, the model store, the hub, the operator's slot, the
console's live state, the taps, the view of the arm), passed to `TeleopService.__init__`; then what reaches back
into the service (the servo link and the training manager call it back; the recordings, demonstrations,
retraining and calibration name what they use of it in a `Protocol`), attached as its typed members.
"""

from __future__ import annotations

from app.core.config import Settings
from app.recording.foxglove import Box
from app.robots.description import get_robot
from app.robots.factory import check_driver
from app.robots.workcell import Scene, default_scene, load_scene
from app.teleop.arm_view import ArmView
from app.teleop.calibration import Calibrations
from app.teleop.demonstration import DemonstrationSession
from app.teleop.hub import Hub
from app.teleop.live_state import LiveState
from app.teleop.models_store import ModelStore
from app.teleop.operator_session import OperatorSession
from app.teleop.operator_slot import OperatorSlot
from app.teleop.recordings import RecordingManager
from app.teleop.retrain import Retraining
from app.teleop.service import TeleopService
from app.teleop.servo_link import ServoLink
from app.teleop.taps import Taps
from app.teleop.training import TrainingManager


def initial_scene(settings: Settings) -> Scene:
    """The workcell at start: `settings.scene` when that file exists (`SceneFileError` when it is not a valid
    scene), else the built-in one."""
    path = settings.scene
    return load_scene(path) if path is not None and path.exists() else default_scene()


def build_service(settings: Settings, scene_targets: tuple[Box, ...] = ()) -> TeleopService:
    """The service for `settings`, not yet started (`await service.start()` starts the servo loop's process).
    `scene_targets`: the boxes recordings show in Foxglove's 3D panel. Raises `EmbodyError` for an unknown robot
    or a driver that cannot drive it (what the servo loop's process would refuse, said here), `SceneFileError`
    for a bad workcell file."""
    description = get_robot(settings.robot)
    check_driver(settings.driver, settings.robot)
    service = TeleopService(
        settings, description, initial_scene(settings),
        models=ModelStore(settings.models_dir, description.name, settings.max_upload_bytes),
        hub=Hub(settings.subscriber_queue), operator=OperatorSlot(), live=LiveState(), taps=Taps(), arm=ArmView(),
        scene_targets=scene_targets)
    service.servo = ServoLink(on_target=service.on_target, on_event=service.on_servo_event,
                              on_status=service.arm.update, on_down=service.on_servo_down, on_up=service.on_servo_up)
    service.training = TrainingManager(settings.models_dir, on_event=service.emit)
    service.recordings = RecordingManager(service, settings.recordings_dir)
    service.operator_session = OperatorSession(service.operator, service.live, service.counters, service.emit,
                                               settings.max_frame_rate_hz)
    service.demonstrations = DemonstrationSession(service)
    service.retraining = Retraining(service)
    service.calibration = Calibrations(service)
    return service


__all__ = ["build_service", "initial_scene"]
