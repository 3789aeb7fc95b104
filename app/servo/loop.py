"""The servo loop's tick: the latest target -> safety filter and collision guard -> driver -> the tick's result.

`ServoLoop` is the arithmetic and the rules of one tick, with no clock and no I/O of its own: the process
(app/servo/process.py) hands it what arrived (`frame`, `command`), runs `tick` at the fixed rate, and sends
what it left in `outbox`. Tests drive it tick by tick on a stepped arm.

Each tick, in order:

1. commands (an e-stop first of all), then the driver's own events (a link's stale state or following error
   latches the e-stop);
2. the newest input since the last tick: the newest operator frame mapped through the active model (the
   mapping runs once per frame used, in this process), or a joint target from the console (a demonstration);
   older frames of the same tick are superseded, never mapped (a burst uses only the newest);
3. the watchdog: no fresh input for `watchdog_timeout` holds the last command;
4. the safety filter and the collision guard, on the fixed tick period (the filter's clock is the tick's due
   time, so its step is one period whatever the lateness);
5. the command to the driver (nothing while the e-stop is latched, or before the driver knows the arm's state);
6. the tick's result: for a tick that used a new input, the `target` message of `/ws/robot` (app/wire:
   `TargetMessage`, with `tick` and `late_us`), and `Status` at `STATUS_HZ` or when the safety state changed;
7. the measured state to `state_sink`, when there is one (`embody serve --ros2-publish`: app/ros2/arm_topics.py),
   every tick the driver's state is known, e-stop or not. A sink that raises is logged once and dropped.

**Between inputs, the target is held** (zero-order hold): each tick filters the last target again, so the
command keeps moving toward it within the filter's velocity and acceleration bounds and stops on it; a gap in
the stream never steps the command, and the next input is approached the same way. This is "hold-last-target"
in the docs and the tests.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson

from app.core.config import Settings
from app.robots.collision_guard import CollisionConfig, make_guard
from app.robots.driver import RobotDriver, RobotState
from app.robots.fast_kinematics import ToolPoseKernel
from app.robots.kinematics import Kinematics
from app.robots.safety import SafetyConfig, SafetyFilter
from app.robots.workcell import Scene
from app.servo import channel
from app.servo.messages import (
    STATUS_HZ,
    Activate,
    CommitScene,
    Direct,
    DiscardScene,
    EStop,
    Event,
    Model,
    PrepareScene,
    Reply,
    Reset,
    Status,
)
from app.servo.smoothing import OneEuroFilter

log = logging.getLogger("embody.servo")

#: s between two events of the same collision/singularity kind
GUARD_EVENT_INTERVAL = 0.5
#: A target's payload: the `/ws/robot` message's JSON, this byte, then `{"recv_t", "angles"}` as JSON.
TARGET_SEPARATOR = b"\x00"


def measured_fields(state: RobotState) -> dict[str, Any]:
    """The measured-state fields of a target and of `GET /api/robot/state` (TargetMessage's `*_measured`)."""
    p = state.tool
    return {
        "q_measured": state.q.tolist(), "dq_measured": state.dq.tolist(),
        "tau": None if state.tau is None else state.tau.tolist(),
        "tool_measured": {"xyz": list(p.xyz), "quat_wxyz": list(p.quat_wxyz)},
        "contacts": [{"link": c.link, "other": c.other, "position": list(c.position), "depth": c.depth,
                      "force": c.force} for c in state.contacts],
    }


def state_record(state: RobotState) -> dict[str, Any]:
    """A measured state as the web process keeps it: `RobotState.record()` (t, q, dq, tool), the measured
    fields and the target the driver accepted."""
    return {**state.record(), **measured_fields(state), "q_target": state.q_target.tolist()}


class ServoLoop:
    """The loop's state and one tick's work (module docstring). Not thread-safe: the tick thread owns it; a
    command that must build something slow (a physics arm's new workcell) runs through `offload`."""

    def __init__(self, settings: Settings, driver: RobotDriver, scene: Scene, rate_hz: float, *,
                 model: Model | None = None, estopped: bool = False, estop_reason: str = "",
                 offload: Callable[[Callable[[], Any], Callable[[Any, BaseException | None], None]], None]
                 | None = None, state_sink: Callable[[RobotState], None] | None = None) -> None:
        self.settings = settings
        self.driver = driver
        self.description = driver.description
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.collision = make_guard(self.description, scene, CollisionConfig(
            self_threshold=settings.collision_self_threshold, scene_threshold=settings.collision_scene_threshold,
            singularity_slowdown=settings.singularity_slowdown, singularity_stop=settings.singularity_stop,
        )) if settings.collision else None
        self.safety = SafetyFilter(self.description, SafetyConfig(
            position_margin=settings.position_margin, velocity_scale=settings.velocity_scale,
            watchdog_timeout=settings.watchdog_timeout), collision=self.collision)
        self.scene = scene
        self._collision_summary = self._summarise_collision()
        self.tool = ToolPoseKernel(Kinematics(self.description))
        self.smoother = (OneEuroFilter(settings.one_euro_min_cutoff, settings.one_euro_beta)
                         if settings.smoothing == "one_euro" else None)
        self.model = model
        self.offload = offload or _run_here
        self.state_sink = state_sink
        self._tick_state: RobotState | None = None  # the state this tick's target message read, if any
        #: what this tick leaves for the channel: (kind, payload): a target's JSON or a message to pickle
        self.outbox: list[tuple[bytes, Any]] = []
        self.frames = {"used": 0, "superseded": 0, "targets": 0, "held": 0}
        self.estop_reason = estop_reason if estopped else ""
        self._latch_at_arming = estopped
        self._frame: tuple[int, int, float | None, np.ndarray] | None = None
        self._superseded: list[int] = []  # the seqs of this tick's frames a newer one replaced
        self._direct: Direct | None = None
        self._commands: list[Any] = []
        self._done: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()  # offloaded work's results
        self._pending_scenes: dict[int, tuple[Scene, Callable[[], None]]] = {}
        #: the held target (rad, the model's output) and what it came from: (seq, recv_ns, angles, out_of_range,
        #: source, the seqs it superseded)
        self.target: np.ndarray | None = None
        self._meta: tuple[int, int, np.ndarray | None, dict[str, float], str | None, list[int]] = \
            (-1, 0, None, {}, None, [])
        self._reported: dict[str, float] = {}
        self._status_every = max(1, round(self.rate_hz / STATUS_HZ))
        self._last_flags: tuple[bool, ...] = ()
        self._ready = False
        self.tick_no = 0
        self.late_ns = 0
        self.lateness: Callable[[], dict[str, float]] = lambda: {"p50": 0.0, "p99": 0.0, "max": 0.0}
        self.overruns: Callable[[], int] = lambda: 0

    # -- what arrives between ticks -------------------------------------------------------------------------------
    def frame(self, seq: int, recv_ns: int, t: float | None, angles: np.ndarray) -> None:
        """An operator frame (the web process validated it). Only the newest of a tick is used."""
        if self.smoother is not None:  # every frame, in order: the filter's speed estimate needs them all
            angles = self.smoother(angles, recv_ns * 1e-9)
        if self._frame is not None:
            self.frames["superseded"] += 1
            self._superseded.append(self._frame[0])
        self._frame = (seq, recv_ns, t, angles)

    def command(self, message: Any) -> None:
        self._commands.append(message)

    # -- the tick ---------------------------------------------------------------------------------------------------
    def tick(self, n: int, due_ns: int, now_ns: int, late_ns: int = 0) -> None:
        self.tick_no, self.late_ns = n, late_ns
        self._tick_state = None
        t = due_ns * 1e-9
        self._run_commands(t, now_ns)
        self._driver_events()
        driver, safety = self.driver, self.safety
        self._ready = driver.ready()
        if not self._ready:  # nothing may be sent before the arm's state is known (a link's first state)
            self._frame = self._direct = None
            self._superseded = []
            self._maybe_status(n)
            return
        if not safety.armed:  # the first known state: a soft start from the measured pose
            safety.arm(driver.read_state().q, t)
            if self._latch_at_arming:
                safety.estop()
                self._latch_at_arming = False
        fresh = self._take_input(t)
        if safety.estopped:  # nothing is sent until a reset; a frame is answered with the held pose
            if fresh and self.target is not None:
                result = safety.filter(self.target, t)
                self._publish_target(result.q, result.actions, now_ns)
            else:
                safety.keep(t)
            self.target = None
        else:
            self._command_arm(t, fresh, now_ns)
        if self.state_sink is not None:
            self._publish_state(self.state_sink)
        self._maybe_status(n)

    def _command_arm(self, t: float, fresh: bool, now_ns: int) -> None:
        safety, driver = self.safety, self.driver
        hold = safety.watchdog(t)
        if hold is not None:
            self.target = None
            driver.send_target(hold.q)
            self.frames["held"] += 1
            self.emit("watchdog_hold", f"no frame for {self.settings.watchdog_timeout * 1000:.0f} ms: holding the "
                      "last safe pose", q=hold.q.tolist())
            return
        if self.target is None:  # nothing to follow: hold the last command, the filter's clock with it
            driver.send_target(safety.keep(t))
            return
        result = safety.filter(self.target, t, fresh=fresh)
        sent = driver.send_target(result.q)
        if not result.accepted:
            self.frames["held"] += 1
        if result.actions:
            self._report_guard(result.actions, t)
        if fresh:
            self._publish_target(sent, result.actions, now_ns)

    def _take_input(self, t: float) -> bool:
        """The newest frame (mapped) or console target since the last tick becomes the held target; True when
        there was one."""
        frame, direct, superseded = self._frame, self._direct, self._superseded
        self._frame = self._direct = None
        self._superseded = []
        if direct is not None:
            self.target = np.asarray(direct.q, dtype=np.float64)
            self._meta = (-1, time.perf_counter_ns(), None, {}, direct.source, [])
            return True
        if frame is None or self.model is None:
            return False
        seq, recv_ns, _, angles = frame
        pipeline = self.model.pipeline
        self.target = pipeline(angles)  # angles outside the bundle's input ranges are clamped first
        self._meta = (seq, recv_ns, angles, pipeline.out_of_range(angles), None, superseded)
        self.frames["used"] += 1
        return True

    def _publish_target(self, sent: np.ndarray, actions: tuple[str, ...], now_ns: int) -> None:
        seq, recv_ns, angles, out_of_range, source, superseded = self._meta
        pose = self.tool.pose(sent).tolist()  # xyz, then the quaternion w, x, y, z
        assert self.target is not None
        msg: dict[str, Any] = {
            "type": "target", "seq": seq, "q": sent.tolist(), "q_raw": self.target.tolist(),
            "tool": {"xyz": pose[:3], "quat_wxyz": pose[3:]},
            "latency_us": (time.perf_counter_ns() - recv_ns) // 1000,
            "safety": list(actions), "out_of_range": out_of_range,
            "tick": self.tick_no, "late_us": self.late_ns // 1000,
        }
        if superseded:
            msg["superseded"] = superseded
        if source:
            msg["source"] = source
        self._tick_state = state = self.driver.read_state()
        msg.update(measured_fields(state))
        # what the web process keeps beside the message: the frame's receipt time and its (smoothed) angles
        extra = {"recv_t": recv_ns * 1e-9, "angles": None if angles is None else angles.tolist()}
        self.frames["targets"] += 1
        self.outbox.append((channel.TARGET, orjson.dumps(msg) + TARGET_SEPARATOR + orjson.dumps(extra)))

    def _publish_state(self, sink: Callable[[RobotState], None]) -> None:
        """The state the tick's target message measured (one read per tick), else the driver's now."""
        state = self._tick_state or self.driver.read_state()
        try:
            sink(state)
        except Exception:  # noqa: BLE001 - a publisher's fault must never stop the arm's control
            log.exception("servo loop: publishing the arm's state failed; it is no longer published (the loop "
                          "goes on)")
            self.state_sink = None

    # -- commands ---------------------------------------------------------------------------------------------------
    def _run_commands(self, t: float, now_ns: int) -> None:
        while not self._done.empty():  # what offloaded work finished, applied here on the tick thread
            self._done.get_nowait()()
        commands, self._commands = self._commands, []
        for cmd in sorted(commands, key=lambda c: not isinstance(c, EStop)):  # an e-stop before anything else
            try:
                self._run(cmd, t, now_ns)
            except Exception as exc:  # noqa: BLE001 - a bad command is answered, the loop goes on
                log.exception("servo command %s failed", type(cmd).__name__)
                if hasattr(cmd, "id"):
                    self._reply(cmd.id, exc)

    def _run(self, cmd: Any, t: float, now_ns: int) -> None:
        if isinstance(cmd, EStop):
            self.estop(cmd.reason, requested_ns=cmd.sent_ns or None, now_ns=now_ns)
        elif isinstance(cmd, Direct):
            self._direct = cmd
        elif isinstance(cmd, Reset):
            self._reset(cmd, t)
        elif isinstance(cmd, Activate):
            self.model = cmd.model
            self._reply(cmd.id)
        elif isinstance(cmd, PrepareScene):
            self._prepare_scene(cmd)
        elif isinstance(cmd, CommitScene):
            scene, swap = self._pending_scenes.pop(cmd.prepared)
            swap()
            if self.collision is not None:
                self.collision.set_scene(scene)
            self.scene = scene
            self._collision_summary = self._summarise_collision()
            self._reply(cmd.id)
        elif isinstance(cmd, DiscardScene):
            self._pending_scenes.pop(cmd.prepared, None)
            self._reply(cmd.id)
        else:
            raise TypeError(f"unknown servo command {type(cmd).__name__}")

    def estop(self, reason: str, *, requested_ns: int | None = None, now_ns: int | None = None) -> None:
        """Latch the e-stop: the driver holds the arm (`RobotDriver.hold`) and nothing more is sent until a
        reset. `requested_ns`: when the web process sent it (the event says how long it took to get here)."""
        was = self.safety.estopped
        self.safety.estop()
        self.target = None
        self.estop_reason = reason
        if self.driver.ready():
            self.driver.hold()
        extra: dict[str, Any] = {"reason": reason, "tick": self.tick_no, "late_us": self.late_ns // 1000}
        if requested_ns is not None and now_ns is not None:  # from the web process's send to this tick
            extra["delay_us"] = (now_ns - requested_ns) // 1000
        self.emit("estop", f"e-stop latched ({reason}); POST /api/robot/reset to clear" if not was
                  else f"e-stop already latched ({reason})", **extra)

    def _reset(self, cmd: Reset, t: float) -> None:
        self.driver.clear()
        if not self.driver.ready():
            self._reply(cmd.id, NotReady("the arm's state is not known (no fresh state from the driver): the e-stop "
                                         "stays latched"))
            return
        self.safety.reset(self.driver.read_state().q, t)
        self._latch_at_arming = False
        self.estop_reason = ""
        self.target = None
        if self.smoother is not None:
            self.smoother.reset()
        self.emit("reset", "e-stop cleared; soft start from the current pose")
        self._reply(cmd.id)

    def _prepare_scene(self, cmd: PrepareScene) -> None:
        scene = cmd.scene
        assert scene is not None

        def done(swap: Any, error: BaseException | None) -> None:  # on the tick thread
            if error is not None:
                self._reply(cmd.id, error)
                return
            self._pending_scenes[cmd.id] = (scene, swap)
            self._reply(cmd.id)

        self.offload(lambda: self.driver.prepare_scene(scene),
                     lambda result, error: self._done.put(lambda: done(result, error)))

    def _reply(self, request_id: int, error: BaseException | None = None) -> None:
        """Answer a request, after a status that shows what it did (the web process reads them in order)."""
        self.outbox.append((channel.PICKLED, self.status()))
        self.outbox.append((channel.PICKLED, Reply(request_id) if error is None
                            else Reply(request_id, str(error), type(error).__name__)))

    # -- events and status ----------------------------------------------------------------------------------------
    def emit(self, kind: str, detail: str, **extra: Any) -> None:
        self.outbox.append((channel.PICKLED, Event(kind, detail, extra)))

    def _driver_events(self) -> None:
        for ev in self.driver.take_events():
            self.emit(ev.kind, ev.detail, **ev.extra)
            if ev.latch and not self.safety.estopped:
                self.estop(ev.kind)

    def _report_guard(self, actions: tuple[str, ...], now: float) -> None:
        """The collision guard's slow-downs and stops as events, at most one per kind per `GUARD_EVENT_INTERVAL`
        (the target's `safety` list carries every one)."""
        for action in actions:
            kind, _, detail = action.partition(":")
            if not kind.startswith(("collision_", "singularity_")):
                continue
            if now - self._reported.get(kind, -1e9) < GUARD_EVENT_INTERVAL:
                continue
            self._reported[kind] = now
            if kind.startswith("collision_"):
                pair, _, distance = detail.rpartition(":")
                self.emit(kind, action, pair=pair.split("/"), distance_m=float(distance))
            else:
                self.emit(kind, action, condition_number=float(detail))

    def _summarise_collision(self) -> dict[str, Any] | None:
        guard = self.collision
        if guard is None:
            return None
        return {"objects": [o.name for o in guard.scene.enabled()], "entries": [list(e) for e in guard.entries]}

    def _flags(self) -> tuple[bool, ...]:
        s = self.safety
        return (s.armed, s.estopped, s.holding, self._ready)

    def _maybe_status(self, n: int) -> None:
        flags = self._flags()
        if n % self._status_every == 0 or flags != self._last_flags:
            self._last_flags = flags
            self.outbox.append((channel.PICKLED, self.status()))

    def status(self) -> Status:
        s, driver = self.safety, self.driver
        measured: dict[str, Any] = {}
        q_target: tuple[float, ...] = ()
        if driver.is_connected:
            try:
                state = driver.read_state()
                measured, q_target = state_record(state), tuple(state.q_target.tolist())
            except Exception:  # noqa: BLE001 - a link without a state yet
                pass
        return Status(tick=self.tick_no, rate_hz=self.rate_hz, late_us=self.lateness(), overruns=self.overruns(),
                      armed=s.armed, estopped=s.estopped, estop_reason=self.estop_reason, holding=s.holding,
                      ready=self._ready, last_command=tuple(s.last_command.tolist()),
                      target=None if self.target is None else tuple(self.target.tolist()), measured=measured,
                      q_target=q_target, frames=dict(self.frames), link=driver.link_status(),
                      model=self.model.id if self.model else None, collision=self._collision_summary)


class NotReady(RuntimeError):
    """A reset while the driver does not know the arm's state."""


def _run_here(work: Callable[[], Any], done: Callable[[Any, BaseException | None], None]) -> None:
    try:
        result = work()
    except Exception as exc:  # noqa: BLE001 - handed to `done`
        done(None, exc)
        return
    done(result, None)
