"""What the console's panel does and shows, on the service's side of the pipe (the service's process).

The panel's widgets live in the scene's process (`app/console/panel.py`); a click there arrives here as a
`Command` and runs against the service: anything that touches the control path (e-stop, reset, activation, a
demonstration take, which commands the robot) is handed to the service's event loop (`call_soon_threadsafe` /
`run_coroutine_threadsafe`), so the safety filter keeps one owner. `state()` words what the panel shows (a
`PanelState`, a few times a second); `notify()` queues a notification for every browser.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from app.console.protocol import COMMANDS, Command, Download, Notify, PanelState, RecordingChoice
from app.operator.angles import MOTION_NAMES
from app.recording import lerobot_export, ros2bag_export, topics
from app.robots.workcell import SCENE_ADAPTER, Scene, load_scene
from app.teleop.service import TeleopService

log = logging.getLogger("embody.console")

#: Event kinds that pop up as notifications, with their colour.
NOTIFY = {"estop": "red", "watchdog_hold": "yellow", "model_switch": "blue", "error": "red", "reset": "green",
          "training": "blue", "calibration": "blue", "operator": "gray"}
#: The stored bundles are listed from disk at most this often (s): the panel refreshes faster than that.
MODELS_TTL_S = 2.0


def _fmt_age(age: float | None) -> str:
    return "never" if age is None else (f"{age * 1000:.0f} ms" if age < 2 else f"{age:.1f} s")


def recording_label(summary: dict[str, Any]) -> str:
    """How the retraining folder names a stored recording: name, kind, length and its pairs."""
    pairs = summary["messages"].get(topics.DEMO_PAIR, 0)
    return (f"{summary['name']} - {summary.get('kind') or 'kind unknown'} - {summary['duration_s']:.1f} s - "
            f"{f'{pairs} pairs' if pairs else 'no pairs'}")


def parse_poses(text: str) -> list[list[float]]:
    """"a1, ..., a7; b1, ..., b7" -> [[7 floats], [7 floats]]; ValueError names the pose and value."""
    poses = []
    for k, part in enumerate(p for p in text.split(";") if p.strip()):
        try:
            values = [float(v) for v in part.replace(",", " ").split()]
        except ValueError as exc:
            raise ValueError(f"pose {k + 1}: {exc}") from None
        if len(values) != 7:
            raise ValueError(f"pose {k + 1} has {len(values)} values; each pose is 7 robot joint degrees")
        poses.append(values)
    if len(poses) < 2:
        raise ValueError("give a start and an end pose, separated by ';'")
    return poses


def range_text(out_of_range: dict[str, float]) -> str:
    """The status line's warning when the last target clamped operator angles to the model's range."""
    if not out_of_range:
        return ""
    parts = ", ".join(f"{MOTION_NAMES.get(k, k)} {v:+.1f} deg" for k, v in out_of_range.items())
    return f"<br/>**OUTSIDE THE MODEL'S RANGE** (held at its edge): {parts}"


def servo_text(servo: Any) -> str:
    """The status line's word on the servo loop: nothing while it runs at real-time priority."""
    if not servo.alive:
        return "<br/>**servo loop down**: restarting it; the arm holds"
    priority = servo.ready.realtime
    if priority["policy"] == "fifo":
        return ""
    return f"<br/>servo loop at {priority['policy']} priority ({priority['detail'] or 'real-time refused'})"


def link_text(link: dict[str, Any] | None) -> str:
    """The status line's word on a real arm's link (the ros2 driver's `link_status`): nothing without a link."""
    if not link:
        return ""
    state = ("**stale**" if link.get("stale") else "holding" if link.get("holding") else
             "connected" if link.get("connected") else "**not connected**")
    age = link.get("state_age_ms")
    worst = link.get("following_error_max_rad")
    return (f"<br/>arm link {state}" + (f", state {age:.0f} ms old" if age is not None else "")
            + (f", largest following error {worst:.3f} rad" if worst is not None else "")
            + (f"<br/>{link['fault']}" if link.get("fault") else ""))


def better(metrics: dict[str, Any] | None) -> tuple[bool, str]:
    """Whether a retrained bundle beats its parent on the held-out pairs (joint MAE), and why."""
    retrain = (metrics or {}).get("retrain") or {}
    before, after = retrain.get("before") or {}, retrain.get("after") or {}
    b, a = before.get("joint_mae_deg"), after.get("joint_mae_deg")
    if a is None:
        return False, "no held-out metrics"
    if b is None:
        return True, f"held-out joint error {a:.2f} deg (no previous figure)"
    return a < b, f"held-out joint error {b:.2f} -> {a:.2f} deg"


class PanelActions:
    def __init__(self, service: TeleopService) -> None:
        self.service = service
        self.recordings = service.recordings
        self.demos = service.demonstrations
        self.recording_id: str | None = None
        self.job_id: str | None = None
        self.auto_activate = False
        self.notifications: deque[Notify] = deque(maxlen=50)
        self.downloads: deque[Download] = deque(maxlen=4)
        self._offered: set[str] = set()
        self._seen_event_t = time.time()
        self._models: tuple[float, list[str]] = (0.0, [])

    # -- the pipe's commands ----------------------------------------------------------------------------------
    def run(self, command: Command) -> None:
        """Run one command from the panel; a bad one is a notification, never an exception into the feeder."""
        handler = COMMANDS.get(command.name)
        if handler is None:
            self.notify("console", f"unknown command {command.name!r}", "red")
            return
        try:
            if command.name == "export":
                self.export(command.client_id, **command.args)
            else:
                getattr(self, handler)(**command.args)
        except Exception as exc:  # noqa: BLE001 - shown in the browser, the service goes on
            self._error(command.name.replace("_", " "), exc)

    def estop(self) -> None:
        self._on_loop(self.service.estop, "console")

    def reset(self) -> None:
        future = self._coro(self.service.reset())
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("reset refused", f.exception()))

    def activate(self, model_id: str) -> None:
        future = self._coro(self.service.activate(model_id))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("activation failed", f.exception()))

    def rollback(self) -> None:
        previous = self.service.previous_model_id
        if not previous:
            self.notify("rollback", "no previous model to roll back to", "yellow")
            return
        self.activate(previous)

    def toggle_recording(self, name: str = "session", kind: str = "teleop") -> None:
        if self.recording_id and self.recording_id in self.recordings.active:
            info = self.recordings.stop(self.recording_id)
            self.notify("recording stopped", f"{info['file']}: {sum(info['messages'].values())} messages")
            self.recording_id = None
        else:
            rec = self.recordings.start(self.recordings.unused_name(name), kind)
            self.recording_id = rec.id

    def export(self, client_id: int | None, format: str = "lerobot") -> None:
        """For that browser: the newest stopped teleoperation or demonstration recording as a LeRobot dataset, or
        (`format` "ros2bag") the newest stopped recording of any kind as a ROS 2 bag, each a zip."""
        if format not in ("lerobot", "ros2bag"):
            raise ValueError(f"export format {format!r} is unknown; formats: lerobot, ros2bag")
        kinds = lerobot_export.EPISODE_KINDS if format == "lerobot" else ros2bag_export.BAG_KINDS
        newest = next((r for r in self.recordings.store.list()
                       if r["kind"] in kinds and r["id"] not in self.recordings.active), None)
        if newest is None:
            raise ValueError("no stopped teleoperation or demonstration recording to export" if format == "lerobot"
                             else "no stopped recording to export")
        path = self.recordings.store.path_of(newest["id"])
        robot = self.service.description.name
        if format == "ros2bag":
            data, filename = ros2bag_export.export_archive(path, f"{newest['id']}-ros2bag", robot=robot)
        else:
            data, filename = lerobot_export.export_archive([path], f"{newest['id']}-lerobot", robot=robot)
        if client_id is not None:
            self.downloads.append(Download(client_id, filename, data))
        self.notify("exported", f"{filename}: {len(data) // 1024} KiB")

    def set_scene(self, scene: dict) -> None:
        """A workcell edited in the panel: validated in full here too, then swapped in as `PUT /api/scene` does."""
        self._replace_scene(SCENE_ADAPTER.validate_python(scene, strict=False))

    def load_scene(self, path: str) -> None:
        self._replace_scene(load_scene(Path(path)))

    def _replace_scene(self, scene: Scene) -> None:
        """`TeleopService.replace_scene` on the service's loop (the driver's side built in a worker thread); a
        scene the driver cannot take, or that cannot be stored, changes nothing and is a notification."""
        future = self._coro(self.service.replace_scene(scene))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("scene refused", f.exception()))

    def play(self, action: str) -> None:
        future = self._coro(self.demos.play(action))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("take failed", f.exception()))

    def play_custom(self, poses: str) -> None:
        future = self._coro(self.demos.play(via_deg=parse_poses(poses)))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("take failed", f.exception()))

    def keep(self) -> None:
        def work() -> None:
            try:
                kept = self.demos.keep()
                self.notify("take kept", f"{kept['pairs']} pairs in {kept['id']}", "green")
            except Exception as exc:  # noqa: BLE001
                self._error("keep failed", exc)
        threading.Thread(target=work, daemon=True, name="console-action").start()

    def discard(self) -> None:
        self.demos.discard()

    def calibrate(self, operator: str = "operator") -> None:
        calibration = self.service.calibration
        if calibration.running:
            self.notify("calibration", "a calibration is already running", "yellow")
            return
        future = self._coro(calibration.begin(operator).run())
        if future is not None:
            def done(f: Any) -> None:
                if f.exception():
                    self._error("calibration failed", f.exception())
                else:
                    self.job_id = f.result()
            future.add_done_callback(done)

    def retrain(self, kind: str = "mapper", recordings: tuple[str, ...] | list[str] = (), steps: int = 0,
                auto: bool = False) -> None:
        """Start a retrain on the recordings picked in the panel (ids), or on every demonstration and calibration
        recording with pairs when none is picked."""
        recs = list(recordings)
        if not recs:
            recs = [s["id"] for s in self.recordings.store.list()
                    if s.get("kind") in ("demonstration", "calibration") and s["messages"].get("/demo/pair")]
        if not recs:
            raise ValueError("no demonstration recordings yet: keep a few takes first")
        self.auto_activate = bool(auto)
        self.job_id = self.service.retraining.start(recs, kind=kind, steps=int(steps) or None).id
        self.notify("retraining", f"job {self.job_id} on {len(recs)} recording(s)")

    def accept(self) -> None:
        job = self.service.training.jobs.get(self.job_id or "")
        if job is not None and job.bundle_id:
            self.activate(job.bundle_id)

    def stop(self) -> None:
        try:
            self.recordings.stop_all()
        except Exception:  # noqa: BLE001
            log.exception("closing recordings failed")

    # -- helpers ----------------------------------------------------------------------------------------------
    def _on_loop(self, fn: Any, *args: Any) -> None:
        loop = self.service.loop
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(fn, *args)

    def _coro(self, coro: Any) -> Any:
        loop = self.service.loop
        if loop is None or not loop.is_running():
            coro.close()
            return None
        return asyncio.run_coroutine_threadsafe(coro, loop)

    def notify(self, title: str, body: str, color: str = "blue") -> None:
        self.notifications.append(Notify(title, body, color))

    def _error(self, what: str, exc: BaseException) -> None:
        log.warning("%s: %s", what, exc)
        self.notify(what, str(exc), "red")

    def recording_choices(self) -> tuple[RecordingChoice, ...]:
        """The stored recordings a retrain can be given, newest first, without those still being written (the
        store summarises a file again only when its size or modification time changed)."""
        store, active = self.recordings.store, self.recordings.active
        stored = []
        for rec_id in store.ids():
            if rec_id in active:
                continue
            try:
                stored.append(store.summary(rec_id))
            except (KeyError, OSError):  # deleted meanwhile
                continue
        stored.sort(key=lambda s: s["modified"], reverse=True)
        return tuple(RecordingChoice(s["id"], recording_label(s), s["messages"].get(topics.DEMO_PAIR, 0))
                     for s in stored)

    def model_ids(self) -> list[str]:
        t, ids = self._models
        if time.monotonic() - t < MODELS_TTL_S:
            return ids
        try:
            ids = [m["id"] for m in self.service.models.list()]
        except Exception:  # noqa: BLE001
            ids = []
        self._models = (time.monotonic(), ids)
        return ids

    # -- what the panel shows ---------------------------------------------------------------------------------
    def state(self) -> PanelState:
        s = self.service
        arm = s.arm
        active = s.active
        st = PanelState()
        run_state = "E-STOP LATCHED" if arm.estopped else ("holding" if arm.holding else "running")
        st.status_md = (f"**{run_state}** - mode *{s.mode}* - model `{active.id if active else 'none'}`"
                        + range_text(s.live.snapshot.out_of_range) + servo_text(s.servo) + link_text(arm.link))
        src = s.live.source
        err = f"<br/>last error: {src.last_error}" if src.last_error else ""
        st.source_md = (f"{'connected' if src.connected else '**not connected**'}"
                        f"{' (' + src.name + ')' if src.name else ''}<br/>"
                        f"{src.rate_hz():.0f} frames/s, last frame {_fmt_age(src.age_s())} ago<br/>"
                        f"{src.frames} frames, {src.errors} errors{err}")
        metrics = (active.metadata.get("metrics") if active else None) or {}
        mae = metrics.get("pipeline_joint_mae_deg")
        st.model_md = (f"active `{active.id if active else 'none'}`"
                       f"{f' - joint MAE {mae:.2f} deg' if isinstance(mae, int | float) else ''}<br/>"
                       f"previous `{s.previous_model_id or '-'}`")
        st.model_ids = tuple(self.model_ids()) or ("(none)",)
        st.rollback_disabled = not s.previous_model_id
        self._recording_state(st)
        st.recordings = self.recording_choices()
        self._demo_state(st)
        self._training_state(st)
        lat = list(s.live.latency_us)
        if lat:
            recent = sorted(lat[-300:])
            st.latency_md = (f"server latency p50 {recent[len(recent) // 2]} us, "
                             f"p99 {recent[min(len(recent) - 1, int(len(recent) * 0.99))]} us")
            st.latency = lat[-300:]
        self._events()
        return st

    def _recording_state(self, st: PanelState) -> None:
        rec = self.recordings.active.get(self.recording_id or "")
        if rec is None:
            self.recording_id = None
            st.rec_label, st.rec_md = "Start recording", "not recording"
        else:
            n = sum(rec.counts.values())
            st.rec_label = "Stop recording"
            st.rec_md = (f"**recording** `{rec.id}` - {rec.info()['duration_s']:.0f} s, {n} messages"
                         f"{f', {rec.dropped} dropped' if rec.dropped else ''}")

    def _demo_state(self, st: PanelState) -> None:
        d = self.demos
        st.play_disabled = d.state == "playing"
        st.keep_disabled = d.state != "review"
        current = self.service.calibration.current
        calib = f"<br/>calibration: {current.message}" if current is not None else ""
        st.demo_md = f"{d.message}<br/>{len(d.kept)} take(s) kept this session{calib}"

    def _training_state(self, st: PanelState) -> None:
        job = self.service.training.jobs.get(self.job_id or "")
        if job is None:
            return
        st.progress = float(job.progress) * 100.0
        st.losses = list(job.losses)
        text = f"job `{job.id}` ({job.kind}): **{job.state}**, step {job.step}"
        if job.error:
            text += f"<br/>{job.error}"
        st.accept_disabled = True
        if job.state == "succeeded" and job.bundle_id:
            is_better, why = better(job.metrics)
            active = self.service.active
            is_active = active is not None and active.id == job.bundle_id
            text += f"<br/>new bundle `{job.bundle_id}`: {why}{' (active)' if is_active else ''}"
            st.accept_disabled = is_active
            if job.id not in self._offered:
                self._offered.add(job.id)
                if self.auto_activate and is_better:
                    self.activate(job.bundle_id)
                    self.notify("new model activated", why, "green")
                else:
                    self.notify("new model ready", f"{job.bundle_id}: {why}. Accept it to activate.", "blue")
        st.train_md = text

    def _events(self) -> None:
        for msg in list(self.service.live.events):
            t = msg.get("t") or 0.0
            if t <= self._seen_event_t:
                continue
            self._seen_event_t = t
            kind = msg.get("kind", "")
            if kind in NOTIFY:
                self.notify(kind.replace("_", " "), msg.get("detail") or "", NOTIFY[kind])
