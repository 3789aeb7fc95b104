"""The teleoperation service as the web process holds it: the operator's frames out to the servo loop, the loop's
results out to everyone who reads them.

The control path itself (mapping, safety filter, collision guard, driver) runs in the servo loop's own process
(app/servo/), at a fixed rate. `TeleopService` is its client and everything around it:

- `drive` hands an operator frame to the loop (one non-blocking write) and to the recorders' taps;
- what the loop sends back arrives on the event loop: each target goes to the `/ws/robot` subscribers (the
  hub), the console (`LiveState`) and the taps; each event the same way; each `Status` updates `arm`, the web
  process's view of the loop's state (e-stop, hold, the measured arm), which the routes and the console read;
- the commands (e-stop, reset, model switch, workcell, a demonstration's targets) go to the loop, which owns
  them; those that can fail wait for its reply;
- the models, the recordings, training, demonstrations and calibration hang off it as typed members, which
  `app.teleop.build.build_service` makes and wires.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import Any

import numpy as np
import orjson

from app.core.config import Settings
from app.recording.foxglove import Box
from app.robots.description import RobotDescription
from app.robots.driver import SceneModelError
from app.robots.factory import SIMULATED_DRIVERS
from app.robots.workcell import Scene, save_scene
from app.servo.loop import TARGET_SEPARATOR
from app.servo.messages import (
    Activate,
    CommitScene,
    Direct,
    DiscardScene,
    EStop,
    Event,
    Model,
    PrepareScene,
    Ready,
    Reset,
    Start,
)
from app.teleop.arm_view import ArmView
from app.teleop.calibration import Calibrations
from app.teleop.demonstration import DemonstrationSession
from app.teleop.hub import Hub
from app.teleop.live_state import LiveState, Snapshot
from app.teleop.models_store import ActiveModel, ModelStore
from app.teleop.operator_session import OperatorSession
from app.teleop.operator_slot import OperatorSlot
from app.teleop.recordings import RecordingManager
from app.teleop.retrain import Retraining
from app.teleop.servo_link import CommandFailed, ServoDown, ServoLink
from app.teleop.taps import Taps
from app.teleop.training import TrainingManager
from app.wire.messages import event

log = logging.getLogger("embody.service")

SERVO_DOWN = "the servo loop is not running (it is being restarted): the robot holds"
NOT_READY = "the arm's state is not known yet (no fresh state from its driver): nothing is sent to it"


def _frame_record(seq: int, t: float | None, angles_deg: list[float], recv_t: float) -> dict[str, Any]:
    """What recorders store of an operator frame (the `OperatorFrame` fields, plus the receipt time)."""
    return {"type": "frame", "seq": seq, "t": t, "angles": list(angles_deg), "recv_t": recv_t}


class TeleopService:
    """The web process's domain state (the active model, the arm as the loop reports it, the counters, the mode,
    the console's scene state) and the hot path (`drive`, what the loop sends back, the commands).

    Built by `app.teleop.build.build_service`, the one place its collaborators are made: those that stand alone
    come in through `__init__`; those that reach back into the service (the servo link's callbacks, the training
    manager's events, the operator's workflows) are attached there right after, as the typed members below."""

    #: The servo loop's process, its channel and its restarts (callbacks: the `on_*` methods below).
    servo: ServoLink
    training: TrainingManager
    #: Every recording of this session (the routes and the console share it).
    recordings: RecordingManager
    #: The operator socket's rules: who drives, takeover, each connection's rate limit, refusals counted.
    operator_session: OperatorSession
    #: The operator's workflows: demonstration takes (one at a time), starting a retrain (the routes, the panel,
    #: calibration), per-operator calibration runs (one at a time).
    demonstrations: DemonstrationSession
    retraining: Retraining
    calibration: Calibrations

    def __init__(self, settings: Settings, description: RobotDescription, scene: Scene, *, models: ModelStore,
                 hub: Hub, operator: OperatorSlot, live: LiveState, taps: Taps, arm: ArmView,
                 scene_targets: tuple[Box, ...] = ()) -> None:
        self.settings = settings
        self.description = description
        self.scene = scene
        self.models = models
        self.active: ActiveModel | None = None
        self.previous_model_id: str | None = None
        self.hub = hub
        self.operator = operator
        self.live = live
        self.taps = taps  # recorders and demonstration takes read every frame, target and event through these
        self.arm = arm  # the loop's state as its last `Status` said
        self.scene_targets = scene_targets  # the boxes recordings show in Foxglove's 3D panel
        self.console_port: int | None = None  # the Viser scene's port while the console runs
        #: the headers every request to that port must carry (its secret: app/console/scene_secret.py)
        self.scene_headers: dict[str, str] = {}
        self.scene_stats: dict[str, float] | None = None  # its render rate and lag (SceneStats.public()), likewise
        self.scene_sockets = {"proxied": 0, "open": 0}  # browsers' scene sockets relayed: since the start, now
        self.counters = {"frames": 0, "targets": 0, "errors": 0, "held": 0}
        #: "teleop": operator frames drive the robot. "demonstration": the robot plays a demonstration action
        #: (through `command_direct`) and operator frames are only recorded, as in the paper's data collection.
        self.mode = "teleop"
        self.started = time.time()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._switch_lock = asyncio.Lock()
        self._scene_lock = asyncio.Lock()

    # -- life cycle -------------------------------------------------------------------------------------------
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.recordings.store.repair_all()  # recordings cut short by an earlier crash become valid MCAP files
        path = self.settings.model_path()
        if path.exists():
            self.active = await asyncio.to_thread(self._prepare, None, path)
            log.info("active model %s (%s)", self.active.id, path.name)
        else:
            log.warning("no model at %s: targets are refused until one is activated", path)
        ready = await self.servo.start(self.servo_start)
        log.info("servo loop: %.0f Hz on %s, priority %s%s", ready.rate_hz, ready.driver, ready.realtime["policy"],
                 f" ({ready.realtime['detail']})" if ready.realtime.get("detail") else "")

    async def stop(self) -> None:
        self.recordings.stop_all()
        self.training.shutdown()
        await self.servo.stop()

    @property
    def loop(self) -> asyncio.AbstractEventLoop | None:
        """The event loop the service runs on (None before `start`): other threads hand it their work."""
        return self._loop

    @property
    def event_loop_name(self) -> str | None:
        """Which event loop the web process runs on ("uvloop", "asyncio"; None before `start`)."""
        return None if self._loop is None else type(self._loop).__module__.split(".")[0]

    def _servo_model(self) -> Model | None:
        active = self.active
        return None if active is None else Model(active.id, active.pipeline.folded())

    def servo_start(self) -> Start:
        """How to build the servo loop now (at start, and after its process died)."""
        measured_q = self.arm.measured.get("q")
        simulated = self.settings.driver in SIMULATED_DRIVERS
        return Start(self.settings, self.scene, self._servo_model(),
                     initial_q=tuple(measured_q) if simulated and measured_q else None,
                     estopped=self.arm.estopped, estop_reason=self.arm.estop_reason)

    # -- what the servo loop sends ----------------------------------------------------------------------------
    def on_target(self, payload: bytes) -> None:
        """A target from the loop (its `/ws/robot` JSON, then the frame's receipt time and angles): to the
        subscribers as it is, to the console's snapshot and to the taps."""
        text, _, extra = payload.partition(TARGET_SEPARATOR)
        self.hub.publish(text.decode())
        msg = orjson.loads(text)
        more = orjson.loads(extra)
        self.counters["targets"] += 1
        xyz = np.array(msg["tool"]["xyz"])
        q = np.array(msg["q"])
        angles = more["angles"]
        self.live.snapshot = Snapshot(time.perf_counter(), msg["seq"], None if angles is None else np.array(angles),
                                      q, np.array(msg["q_raw"]), xyz, tuple(msg["safety"]), msg["out_of_range"],
                                      np.array(msg["q_measured"]) if msg.get("q_measured") else None)
        self.live.latency_us.append(msg["latency_us"])
        self.live.trail.append(xyz)
        if self.taps.active:
            self.taps.publish("/robot/target", {**msg, "recv_t": more["recv_t"]})

    def on_servo_event(self, ev: Event) -> None:
        """An event from the loop: the web process's view of the arm follows it, then everyone is told."""
        if ev.kind == "estop":
            self.arm.estopped, self.arm.estop_reason = True, ev.extra.get("reason", "")
        elif ev.kind == "watchdog_hold":
            self.counters["held"] += 1
        self.emit(ev.kind, ev.detail, **ev.extra)

    def on_servo_down(self, detail: str) -> None:
        """The loop's process ended: the arm holds (the loop's watchdog), the link restarts it."""
        self.arm.holding = True
        self.emit("servo_down", detail)

    def on_servo_up(self, ready: Ready, restarted: bool) -> None:
        """The loop's process is ready; after a restart, say so."""
        if restarted:
            self.emit("servo_up", "the servo loop restarted: a soft start from the measured pose",
                      pid=ready.pid, rate_hz=ready.rate_hz)

    # -- events -----------------------------------------------------------------------------------------------
    def emit(self, kind: str, detail: str | None = None, **extra: Any) -> None:
        """Publish an event to subscribers, the console and recorders. The hub and the taps belong to the event
        loop's thread: called from another thread while the loop runs (a route's worker, a take's writer), the
        publishing is handed to the loop (and dropped once the loop has stopped)."""
        loop = self._loop
        if loop is not None and not _on_loop(loop):
            if loop.is_running():
                loop.call_soon_threadsafe(lambda: self._publish_event(kind, detail, extra))
            return
        self._publish_event(kind, detail, extra)

    def _publish_event(self, kind: str, detail: str | None, extra: dict[str, Any]) -> None:
        msg = event(kind, detail, t=time.time(), **extra)
        self.live.events.append(msg)
        self.hub.publish(json.dumps(msg))
        self.taps.publish("/events", msg)

    # -- frames -----------------------------------------------------------------------------------------------
    def drive(self, seq: int, t: float | None, angles_deg: list[float], recv_ns: int) -> str | None:
        """One validated frame (`seq`, sender's `t`, 12 angles in degrees) received at `recv_ns`
        (`time.perf_counter_ns()`), on to the servo loop; None, or why the robot could not be driven with it."""
        now = recv_ns * 1e-9
        self.live.source.frame(now)
        self.counters["frames"] += 1
        if self.mode == "demonstration":  # the operator mimics; the robot plays the action
            self.live.snapshot = self.live.snapshot._replace(seq=seq, angles=np.array(angles_deg, dtype=float))
        elif self.active is None:
            return "no model is active: activate one (POST /api/models/{id}/activate); the robot holds"
        elif not self.servo.send_frame(seq, t, angles_deg, recv_ns):
            return SERVO_DOWN
        elif not self.arm.ready:  # taken, but nothing moves until the driver knows the arm's state
            return NOT_READY
        if self.taps.active:
            self.taps.publish("/operator/frame", _frame_record(seq, t, angles_deg, now))
        return None

    def command_direct(self, q: np.ndarray, source: str = "demonstration") -> bool:
        """Command joint positions that come from the console itself (a demonstration action), through the
        servo loop's safety filter and out to the same subscribers, with `seq` -1 and `source` set; False when
        the loop is down."""
        return self.servo.send(Direct(tuple(float(x) for x in np.asarray(q, dtype=float)), source))

    # -- commands ---------------------------------------------------------------------------------------------
    def estop(self, reason: str = "operator") -> None:
        """Latch the e-stop (the loop applies it at its next tick; its `estop` event follows)."""
        self.arm.estopped, self.arm.estop_reason = True, reason
        if not self.servo.send(EStop(reason, time.perf_counter_ns())):
            log.warning("e-stop with the servo loop down: it restarts latched")

    async def reset(self) -> None:
        """Clear the e-stop (and a hold): the loop re-arms from the measured pose, a soft start. Raises
        `ServoDown`, or `CommandFailed` when the arm's state is not known (a stale link)."""
        await self.servo.request(Reset)
        self.arm.estopped, self.arm.estop_reason = False, ""

    def _prepare(self, model_id: str | None, path: Any) -> ActiveModel:
        return self.models.prepare(model_id, path, use_baseline=self.settings.pipeline == "baseline")

    async def activate(self, model_id: str) -> ActiveModel:
        """Load, prepare and swap in a stored model: the servo loop maps the next frame with it."""
        async with self._switch_lock:
            prepared = await asyncio.to_thread(self._prepare, model_id, None)
            folded = Model(prepared.id, prepared.pipeline.folded())
            await self.servo.request(lambda rid: Activate(rid, folded))
            previous = self.active
            self.active = prepared
            if previous is not None and previous.id != prepared.id:
                self.previous_model_id = previous.id
            self.emit("model_switch", f"active model {prepared.id}", model=prepared.id,
                      previous=previous.id if previous else None)
            return prepared

    async def replace_scene(self, scene: Scene) -> None:
        """Swap in a validated workcell: the servo loop builds what it needs (a physics arm's model, off its
        tick), the file is written (when `settings.scene` is set), then the loop swaps both in between two
        ticks. Raises `SceneModelError` (the loop cannot take it) or `OSError` (the file), nothing changed.
        `PUT /api/scene` and the console's workcell edits both come through here."""
        async with self._scene_lock:
            prepared: list[int] = []

            def prepare(rid: int) -> PrepareScene:
                prepared.append(rid)
                return PrepareScene(rid, scene)

            try:
                await self.servo.request(prepare)
            except CommandFailed as exc:
                raise SceneModelError(str(exc)) from exc
            try:
                if self.settings.scene is not None:
                    save_scene(scene, self.settings.scene)
            except OSError:
                await self.servo.request(lambda rid: DiscardScene(rid, prepared[0]))
                raise
            await self.servo.request(lambda rid: CommitScene(rid, prepared[0]))
            self.scene = scene
            self.emit("scene", f"workcell: {len(scene.objects)} objects", objects=[o.name for o in scene.objects])

    def robot_state(self) -> dict[str, Any]:
        """`GET /api/robot/state`: the arm as the servo loop last measured it, the accepted target, the safety
        state."""
        arm = self.arm
        measured = arm.measured
        return {
            **{k: measured.get(k) for k in ("t", "q", "dq", "tool")},
            "q_target": arm.q_target,
            "joint_names": list(self.description.joint_names),
            "estopped": arm.estopped, "holding": arm.holding, "armed": arm.armed,
            **{k: measured.get(k) for k in ("q_measured", "dq_measured", "tau", "tool_measured", "contacts")},
        }

    def measured_record(self) -> dict[str, Any] | None:
        """The measured state as recordings store it (`RobotState.record()`: t, q, dq, tool); None before the
        loop's first status."""
        m = self.arm.measured
        return {k: m[k] for k in ("t", "q", "dq", "tool")} if m else None


def _on_loop(loop: asyncio.AbstractEventLoop) -> bool:
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False


__all__ = ["NOT_READY", "SERVO_DOWN", "CommandFailed", "ServoDown", "TeleopService"]
