"""The teleoperation service: frame -> (cos, sin) -> mapper -> decoder -> joints -> safety -> driver -> subscribers.

`TeleopService` owns the pieces and the hot path (`handle_frame`), which runs synchronously on the event loop
inside the operator socket's task: it never awaits, never waits for rendering, recording, training or a slow
client. Everything downstream reads what it leaves: `/ws/robot` subscribers through the hub's bounded queues,
the Viser scene through `LiveState`, recorders through non-blocking taps.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson

from app.core.config import Settings
from app.core.cpus import usable_cpus
from app.core.realtime import Priority
from app.core.sched_slice import Slice
from app.recording.foxglove import Box
from app.robots.collision_guard import CollisionConfig, make_guard
from app.robots.description import get_robot
from app.robots.driver import RobotDriver, RobotState
from app.robots.factory import make_driver
from app.robots.fast_kinematics import ToolPoseKernel
from app.robots.kinematics import Kinematics
from app.robots.safety import SafetyConfig, SafetyFilter
from app.robots.workcell import Scene, default_scene, load_scene, save_scene
from app.teleop.busy_poll import MIN_CPUS_TO_SPIN_BESIDE_LOAD, BusyPoller
from app.teleop.calibration import Calibrations
from app.teleop.cpu_pin import pin_loop_thread
from app.teleop.demonstration import DemonstrationSession
from app.teleop.hub import Hub
from app.teleop.live_state import LiveState, Snapshot
from app.teleop.models_store import ActiveModel, ModelStore
from app.teleop.operator_session import OperatorSession
from app.teleop.operator_slot import OperatorSlot
from app.teleop.prewarm import Prewarmer
from app.teleop.recordings import RecordingManager
from app.teleop.retrain import Retraining
from app.teleop.smoothing import OneEuroFilter
from app.teleop.taps import Taps
from app.teleop.training import TrainingManager
from app.wire.messages import OperatorFrame, event, parse_frame_fast

log = logging.getLogger("embody.service")

#: s between two events of the same collision/singularity kind
GUARD_EVENT_INTERVAL = 0.5
#: The frame `rehearse` parses (its values are not used: the parse's code is what it warms).
REHEARSAL_FRAME = json.dumps({"type": "frame", "seq": 0, "t": 0.0, "angles": [0.0] * 12})


def _frame_record(seq: int, t: float | None, angles_deg: list[float], recv_t: float) -> dict[str, Any]:
    """What recorders store of an operator frame (the `OperatorFrame` fields, plus the receipt time)."""
    return {"type": "frame", "seq": seq, "t": t, "angles": list(angles_deg), "recv_t": recv_t}


def _target_message(seq: int, sent: np.ndarray, q_raw: np.ndarray, pose: np.ndarray, actions: tuple[str, ...],
                    out_of_range: dict[str, float] | None) -> dict[str, Any]:
    """An app.wire.messages.TargetMessage as a dict for orjson (tests/wire check the keys against the model),
    before its measured-state fields and `latency_us`."""
    p = pose.tolist()
    return {
        "type": "target",
        "seq": seq,
        "q": sent.tolist(),
        "q_raw": q_raw.tolist(),
        "tool": {"xyz": p[:3], "quat_wxyz": p[3:]},
        "latency_us": 0,
        "safety": list(actions),
        "out_of_range": out_of_range or {},
    }


def _measured(state: RobotState) -> dict[str, Any]:
    """The measured-state fields of a target and of `GET /api/robot/state` (TargetMessage's `*_measured`)."""
    p = state.tool
    return {
        "q_measured": state.q.tolist(), "dq_measured": state.dq.tolist(),
        "tau": None if state.tau is None else state.tau.tolist(),
        "tool_measured": {"xyz": list(p.xyz), "quat_wxyz": list(p.quat_wxyz)},
        "contacts": [{"link": c.link, "other": c.other, "position": list(c.position), "depth": c.depth,
                      "force": c.force} for c in state.contacts],
    }


class TeleopService:
    def __init__(self, settings: Settings, driver: RobotDriver | None = None,
                 scene_targets: tuple[Box, ...] = ()) -> None:
        self.settings = settings
        self.description = get_robot(settings.robot)
        scene_file = settings.scene
        self.scene: Scene = load_scene(scene_file) if scene_file is not None and scene_file.exists() \
            else default_scene()
        if driver is None:  # the physics arm's contact geometry is the workcell at start
            driver = make_driver(settings.driver, robot=settings.robot, scene=self.scene,
                                 control_rate_hz=settings.control_rate_hz)
        self.driver = driver
        self.collision = make_guard(self.description, self.scene, CollisionConfig(
            self_threshold=settings.collision_self_threshold, scene_threshold=settings.collision_scene_threshold,
            singularity_slowdown=settings.singularity_slowdown, singularity_stop=settings.singularity_stop,
        )) if settings.collision else None
        self.safety = SafetyFilter(self.description, SafetyConfig(
            position_margin=settings.position_margin, velocity_scale=settings.velocity_scale,
            watchdog_timeout=settings.watchdog_timeout), collision=self.collision)
        self._reported: dict[str, float] = {}  # collision/singularity event kind -> when last published
        self.kin = Kinematics(self.description)
        self.tool = ToolPoseKernel(self.kin)  # the tool pose of every target, one compiled call
        self.models = ModelStore(settings.models_dir, self.description.name, settings.max_upload_bytes)
        self.active: ActiveModel | None = None
        self.previous_model_id: str | None = None
        self.hub = Hub(settings.subscriber_queue)
        self.operator = OperatorSlot()
        self.live = LiveState()
        self.taps = Taps()  # recorders and demonstration takes read the hot path through these
        self.training = TrainingManager(settings.models_dir, on_event=self.emit)
        #: Every recording of this session (the routes and the console share it); `scene_targets`: the boxes
        #: recordings show in Foxglove's 3D panel.
        self.recordings = RecordingManager(self, settings.recordings_dir)
        self.scene_targets = scene_targets
        self.console_port: int | None = None  # the Viser scene's port while the console runs
        #: the headers every request to that port must carry (its secret: app/console/scene_secret.py)
        self.scene_headers: dict[str, str] = {}
        self.scene_stats: dict[str, float] | None = None  # its render rate and lag (SceneStats.public()), likewise
        #: While the scene runs: gives it a browser's scene socket (descriptor, upgrade request) -> taken
        #: (app/console/host.py, app/api/routes/scene_proxy.py); and how each scene socket was served.
        self.scene_handoff: Callable[[int, bytes], bool] | None = None
        self.scene_sockets = {"handed_off": 0, "proxied": 0}
        self.priority: Priority | None = None  # the control path's scheduling, when `realtime` raised it
        self.slice: Slice | None = None  # the control path's scheduler slice, once its thread asked for one
        self.smoother = (OneEuroFilter(settings.one_euro_min_cutoff, settings.one_euro_beta)
                         if settings.smoothing == "one_euro" else None)
        self.counters = {"frames": 0, "targets": 0, "errors": 0, "held": 0}
        #: The operator socket's rules: who drives, takeover, each connection's rate limit, refusals counted.
        self.operator_session = OperatorSession(self.operator, self.live, self.counters, self.emit,
                                                settings.max_frame_rate_hz)
        #: "teleop": operator frames drive the robot. "demonstration": the robot plays a demonstration action
        #: (through `command_direct`) and operator frames are only recorded, as in the paper's data collection.
        self.mode = "teleop"
        #: The operator's workflows: demonstration takes (one at a time), starting a retrain (the routes, the
        #: panel, calibration), per-operator calibration runs (one at a time).
        self.demonstrations = DemonstrationSession(self)
        self.retraining = Retraining(self)
        self.calibration = Calibrations(self)
        self.started = time.time()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None  # the loop's thread (threading.get_ident), set by `start`
        self._watchdog_task: asyncio.Task | None = None
        self._busy_task: asyncio.Task | None = None
        self.busy_poller: BusyPoller | None = None  # settings.busy_poll: spins the loop while frames stream
        self._prewarm_task: asyncio.Task | None = None
        self.prewarmer: Prewarmer | None = None  # settings.prewarm: rehearses the hot path before each frame
        self.rehearsal_errors = 0  # rehearsals that raised (`rehearse`)
        self.other_cpus: set[int] | None = None  # settings.cpu: the CPUs left to everything but the event loop
        self._switch_lock = asyncio.Lock()

    # -- life cycle -------------------------------------------------------------------------------------------
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        cpus = usable_cpus()  # before the pin below
        if self.settings.cpu is not None:  # first: the threads started below inherit the pin
            self.other_cpus = pin_loop_thread(self.settings.cpu)
            self.training.cpus = self.other_cpus
        self.recordings.store.repair_all()  # recordings cut short by an earlier crash become valid MCAP files
        self.driver.connect()
        self.safety.arm(self.driver.read_state().q, time.perf_counter())
        path = self.settings.model_path()
        if path.exists():
            self.active = await asyncio.to_thread(self._prepare, None, path)
            log.info("active model %s (%s)", self.active.id, path.name)
        else:
            log.warning("no model at %s: targets are refused until one is activated", path)
        self._watchdog_task = asyncio.create_task(self._watchdog_loop(), name="embody-watchdog")
        if self.settings.busy_poll:  # with the prewarm, the spin rehearses too
            # with no CPU to spare, the spin stops while a training job runs or a browser here renders the scene
            # (app/teleop/busy_poll.py)
            pause = self._no_cpu_to_spin if cpus < MIN_CPUS_TO_SPIN_BESIDE_LOAD else None
            poller = self.busy_poller = BusyPoller(lambda: self.live.source.last_frame_t,
                                                   rehearse=self.rehearse if self.settings.prewarm else None,
                                                   pause=pause)
            self._busy_task = asyncio.create_task(poller.run(), name="embody-busy-poll")
        if self.settings.prewarm:
            standby = None if self.busy_poller is None else (lambda: poller.spinning)
            self.prewarmer = Prewarmer(self.live.source.times, self.rehearse, standby=standby)
            self._prewarm_task = asyncio.create_task(self.prewarmer.run(), name="embody-prewarm")

    def _no_cpu_to_spin(self) -> bool:
        """A training job runs, or a browser on this machine has the scene open (the scene's last report)."""
        return self.training.running() > 0 or bool((self.scene_stats or {}).get("local_browsers"))

    @property
    def event_loop_name(self) -> str | None:
        """Which event loop the control path runs on ("uvloop", "asyncio"; None before `start`)."""
        return None if self._loop is None else type(self._loop).__module__.split(".")[0]

    async def stop(self) -> None:
        for task in (self._watchdog_task, self._busy_task, self._prewarm_task):
            if task:
                task.cancel()
        self.recordings.stop_all()
        self.training.shutdown()
        self.driver.disconnect()

    @property
    def loop(self) -> asyncio.AbstractEventLoop | None:
        """The event loop the service runs on (None before `start`): other threads hand it their work."""
        return self._loop

    # -- events -----------------------------------------------------------------------------------------------
    def emit(self, kind: str, detail: str | None = None, **extra: Any) -> None:
        """Publish an event to subscribers, the console and recorders. The hub and the taps belong to the event
        loop's thread: called from another thread while the loop runs (a route's worker, a take's writer), the
        publishing is handed to the loop (and dropped once the loop has stopped)."""
        loop = self._loop
        if loop is not None and threading.get_ident() != self._loop_thread:
            if loop.is_running():
                loop.call_soon_threadsafe(lambda: self._publish_event(kind, detail, extra))
            return
        self._publish_event(kind, detail, extra)

    def _publish_event(self, kind: str, detail: str | None, extra: dict[str, Any]) -> None:
        msg = event(kind, detail, t=time.time(), **extra)
        self.live.events.append(msg)
        self.hub.publish(json.dumps(msg))
        self._tap("/events", msg)

    def _tap(self, topic: str, msg: dict[str, Any]) -> None:
        self.taps.publish(topic, msg)

    # -- the hot path -----------------------------------------------------------------------------------------
    def handle_frame(self, frame: OperatorFrame, recv_ns: int) -> dict[str, Any] | None:
        """`handle_values` for a validated `OperatorFrame`."""
        return self.handle_values(frame.seq, frame.t, frame.angles, recv_ns)

    def handle_values(self, seq: int, t: float | None, angles_deg: list[float], recv_ns: int) -> dict[str, Any] | None:
        """Turn one validated frame (`seq`, sender's `t`, 12 angles in degrees) received at `recv_ns`
        (`time.perf_counter_ns()`) into a safe target, send it and publish it. Returns the target message,
        `{"type": "recorded", ...}` in demonstration mode, or None when no model is active.

        Every step is one compiled call or a few plain operations (see app/core/jit.py for why that matters
        more than arithmetic here)."""
        active = self.active  # one read: a switch between frames is atomic for this frame
        now = recv_ns * 1e-9
        angles = np.array(angles_deg, dtype=np.float64)
        if self.smoother is not None:
            angles = self.smoother(angles, now)
        if self.mode == "demonstration":  # the operator mimics; the robot plays the action
            self._count_frame(now)
            self.live.snapshot = self.live.snapshot._replace(seq=seq, angles=angles)
            if self.taps.active:
                self._tap("/operator/frame", _frame_record(seq, t, angles_deg, now))
            return {"type": "recorded", "seq": seq}
        if active is None:
            self._count_frame(now)
            return None
        q_raw = active.pipeline(angles)  # angles outside the bundle's input ranges are clamped first
        msg = self._command(q_raw, now, recv_ns, seq, angles, out_of_range=active.pipeline.out_of_range(angles))
        self._count_frame(now)  # bookkeeping after the target is out
        if self.taps.active:
            self._tap("/operator/frame", _frame_record(seq, t, angles_deg, now))
            self._tap("/robot/target", {**msg, "recv_t": now})
        return msg

    def rehearse(self, now: float | None = None) -> bool:
        """Run the hot path's work once on the last frame and send, publish and change nothing: the parse (of a
        fixed frame), the network, the safety filter's and the collision guard's compiled calls on copies of
        their state (`SafetyFilter.rehearse`), the tool pose, the driver's state read and the target message's
        serialisation. The prewarmer (app/teleop/prewarm.py) calls it just before the next frame is due, so
        that frame runs from warm caches. `now`: the time the filter's rehearsal takes (default
        `time.perf_counter()`). False (nothing run) without a model, a frame, an armed filter, or in
        demonstration mode, and when it fails: a rehearsal's error is counted (`rehearsal_errors` in health's
        prewarm), the first one logged with its traceback, and never reaches the task that called it (the
        frame itself runs and reports as without rehearsals)."""
        try:
            return self._rehearse(now)
        except Exception:  # noqa: BLE001 - the busy poller and the prewarmer must go on
            self.rehearsal_errors += 1
            if self.rehearsal_errors == 1:
                log.exception("the hot path's rehearsal failed (counted from now on, not logged again)")
            return False

    def _rehearse(self, now: float | None) -> bool:
        active, snap = self.active, self.live.snapshot
        if active is None or snap.angles is None or self.mode != "teleop" or not self.safety.armed \
                or self.safety.estopped:
            return False
        parse_frame_fast(REHEARSAL_FRAME)
        q_raw = active.pipeline(snap.angles)
        out_of_range = active.pipeline.out_of_range(snap.angles)
        q = self.safety.rehearse(q_raw, time.perf_counter() if now is None else now)
        if q is None:
            return False
        msg = _target_message(snap.seq, q, q_raw, self.tool.pose(q), (), out_of_range)
        msg.update(_measured(self.driver.read_state()))
        orjson.dumps(msg).decode()
        return True

    def _count_frame(self, now: float) -> None:
        self.live.source.frame(now)
        self.counters["frames"] += 1

    def command_direct(self, q: np.ndarray, source: str = "demonstration") -> dict[str, Any]:
        """Command joint positions that come from the console itself (a demonstration action), through the
        same safety filter and out to the same subscribers, with `seq` -1 and `source` set."""
        recv_ns = time.perf_counter_ns()
        msg = self._command(np.asarray(q, dtype=float), recv_ns * 1e-9, recv_ns, -1, self.live.snapshot.angles,
                            source=source)
        if self.taps.active:
            self._tap("/robot/target", {**msg, "recv_t": recv_ns * 1e-9})
        return msg

    def _command(self, q_raw: np.ndarray, now: float, recv_ns: int, seq: int, angles: np.ndarray | None,
                 source: str | None = None, out_of_range: dict[str, float] | None = None) -> dict[str, Any]:
        result = self.safety.filter(q_raw, now)
        sent = self.driver.send_target(result.q)
        pose = self.tool.pose(sent)  # (7,): xyz, then the quaternion w, x, y, z
        msg = _target_message(seq, sent, q_raw, pose, result.actions, out_of_range)
        if source:
            msg["source"] = source
        measured = self.driver.read_state()
        msg.update(_measured(measured))
        msg["latency_us"] = (time.perf_counter_ns() - recv_ns) // 1000
        self.hub.publish(orjson.dumps(msg).decode())  # ~10x faster than json.dumps for this message
        self.counters["targets"] += 1
        if not result.accepted:
            self.counters["held"] += 1
        if result.actions:
            self._report_guard(result.actions, now)
        live = self.live
        xyz = pose[:3]
        live.snapshot = Snapshot(now, seq, angles, sent, q_raw, xyz, result.actions, msg["out_of_range"],
                                 measured.q)
        live.latency_us.append(msg["latency_us"])
        live.trail.append(xyz)
        return msg

    def _report_guard(self, actions: tuple[str, ...], now: float) -> None:
        """Publish the collision guard's slow-downs and stops as events, at most one per kind per
        `GUARD_EVENT_INTERVAL` (the target's `safety` list carries every one)."""
        for action in actions:
            kind, _, detail = action.partition(":")
            if not kind.startswith(("collision_", "singularity_")):
                continue
            if now - self._reported.get(kind, -1e9) < GUARD_EVENT_INTERVAL:
                continue
            self._reported[kind] = now
            extra: dict[str, Any] = {}
            if kind.startswith("collision_"):
                pair, _, distance = detail.rpartition(":")
                extra = {"pair": pair.split("/"), "distance_m": float(distance)}
            else:
                extra = {"condition_number": float(detail)}
            self.emit(kind, action, **extra)

    def set_scene(self, scene: Scene, swap_driver: Callable[[], None] | None = None) -> None:
        """Swap in a validated workcell (event-loop thread: between two commands): the driver's contact geometry
        (a physics arm's model, built first: `SceneModelError` when it cannot be) and the safety filter's, persisted
        atomically to `settings.scene` when set, before the swap (a failed build or write changes nothing).
        `swap_driver`: what `driver.prepare_scene(scene)` returned, when the caller built it off the loop."""
        if swap_driver is None:
            swap_driver = self.driver.prepare_scene(scene)
        if self.settings.scene is not None:
            save_scene(scene, self.settings.scene)
        swap_driver()
        if self.collision is not None:
            self.collision.set_scene(scene)
        self.scene = scene
        self.emit("scene", f"workcell: {len(scene.objects)} objects", objects=[o.name for o in scene.objects])

    async def replace_scene(self, scene: Scene) -> None:
        """Swap in a validated workcell from the event loop without building on it: the driver's side (a physics
        arm's model) is built in a worker thread, then `set_scene` swaps both in between two commands. Raises as
        `set_scene` does (`SceneModelError`, `OSError`), nothing changed. `PUT /api/scene` and the console's
        workcell edits both come through here."""
        swap_driver = await asyncio.to_thread(self.driver.prepare_scene, scene)
        self.set_scene(scene, swap_driver)

    async def _watchdog_loop(self) -> None:
        period = min(0.02, self.settings.watchdog_timeout / 4)
        while True:
            await asyncio.sleep(period)
            try:
                result = self.safety.watchdog(time.perf_counter())
                if result is not None:
                    self.driver.send_target(result.q)
                    self.counters["held"] += 1
                    self.emit("watchdog_hold", f"no frame for {self.settings.watchdog_timeout * 1000:.0f} ms: "
                              "holding the last safe pose", q=result.q.tolist())
            except Exception:
                log.exception("watchdog check failed")

    # -- commands ---------------------------------------------------------------------------------------------
    def estop(self, reason: str = "operator") -> None:
        self.safety.estop()
        self.driver.send_target(self.safety.last_command)
        self.emit("estop", f"e-stop latched ({reason}); POST /api/robot/reset to clear")

    def reset(self) -> None:
        self.safety.reset(self.driver.read_state().q, time.perf_counter())
        if self.smoother is not None:
            self.smoother.reset()
        self.emit("reset", "e-stop cleared; soft start from the current pose")

    def _prepare(self, model_id: str | None, path: Any) -> ActiveModel:
        return self.models.prepare(model_id, path, use_baseline=self.settings.pipeline == "baseline")

    async def activate(self, model_id: str) -> ActiveModel:
        """Load, prepare and swap in a stored model. The swap is one reference assignment on the loop."""
        async with self._switch_lock:
            prepared = await asyncio.to_thread(self._prepare, model_id, None)
            previous = self.active
            self.active = prepared
            if previous is not None and previous.id != prepared.id:
                self.previous_model_id = previous.id
            self.emit("model_switch", f"active model {prepared.id}", model=prepared.id,
                      previous=previous.id if previous else None)
            return prepared

    def robot_state(self) -> dict[str, Any]:
        state = self.driver.read_state()
        return {
            **state.record(), "q_target": state.q_target.tolist(),
            "joint_names": list(self.description.joint_names),
            "estopped": self.safety.estopped, "holding": self.safety.holding, "armed": self.safety.armed,
            **_measured(state),
        }
