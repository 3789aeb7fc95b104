"""The console's GUI panel (Viser): e-stop and reset on top, then source, model, recording, demonstration,
retraining and latency folders.

Callbacks run in Viser's threads. Anything that touches the control path (e-stop, reset, activation, a
demonstration take, which commands the robot) is handed to the service's event loop
(`call_soon_threadsafe` / `run_coroutine_threadsafe`): the safety filter has one owner. `refresh()` is called by
the render thread a few times a second and writes a GUI value only when its text changed.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

from app.console.plots import LatencyPlot, LossPlot
from app.learning.jobs import DEFAULT_FINE_TUNE_STEPS, TRAINING_KINDS
from app.operator.actions import ACTION_NAMES
from app.operator.angles import MOTION_NAMES
from app.recording.lerobot_export import EPISODE_KINDS, export_archive
from app.recording.topics import RECORDING_KINDS
from app.session.calibration import Calibration
from app.session.demonstration import session_for
from app.session.retrain import start_retrain

log = logging.getLogger("embody.console")

#: Event kinds that pop up as notifications, with their colour.
NOTIFY = {"estop": "red", "watchdog_hold": "yellow", "model_switch": "blue", "error": "red", "reset": "green",
          "training": "blue", "calibration": "blue", "operator": "gray"}


def _fmt_age(age: float | None) -> str:
    return "never" if age is None else (f"{age * 1000:.0f} ms" if age < 2 else f"{age:.1f} s")


class Panel:
    def __init__(self, server: Any, service: Any) -> None:
        self.server = server
        self.service = service
        self.recordings = service.recordings
        self.demos = session_for(service)
        self.calibration: Any = None
        self.recording_id: str | None = None
        self.job_id: str | None = None
        self._offered: set[str] = set()
        self._texts: dict[int, str] = {}
        self._seen_event_t = time.time()
        #: Beyond loopback the service has an API token: every control but the e-stop then needs it.
        self.token: str | None = service.settings.api_token
        self._authorised: set[int] = set()
        server.on_client_connect(self._on_connect)
        gui = server.gui
        gui.configure_theme(control_layout="fixed", control_width="large", dark_mode=False, show_logo=False)

        # Always visible: e-stop and reset, and one status line.
        self.estop = gui.add_button("E-STOP", color="red", icon=None, hint="latch the e-stop: the robot holds")
        self.reset = gui.add_button("Reset (clear e-stop)", color="green")
        self.status = gui.add_markdown("starting...")
        self.estop.on_click(lambda _: self._on_loop(self.service.estop, "console"))
        self.reset.on_click(self._guard(lambda: self._on_loop(self.service.reset)))

        with gui.add_folder("Source"):
            self.source = gui.add_markdown("")
        with gui.add_folder("Model"):
            self.model_md = gui.add_markdown("")
            self.model_choice = gui.add_dropdown("Stored bundles", self._model_ids() or ["(none)"])
            self.activate_btn = gui.add_button("Activate selected")
            self.rollback_btn = gui.add_button("Roll back to previous", color="orange")
            self.activate_btn.on_click(self._guard(lambda: self._activate(self.model_choice.value)))
            self.rollback_btn.on_click(self._guard(lambda: self._rollback()))
        with gui.add_folder("Recording"):
            self.rec_name = gui.add_text("Name", "session")
            self.rec_kind = gui.add_dropdown("Kind", RECORDING_KINDS)
            self.rec_btn = gui.add_button("Start recording", color="red")
            self.rec_md = gui.add_markdown("not recording")
            self.rec_btn.on_click(self._guard(lambda: self._toggle_recording()))
            self.export_btn = gui.add_button("Export newest as LeRobot dataset",
                                             hint="the newest teleoperation or demonstration recording, downloaded "
                                                  "as a zip (POST /api/recordings/{id}/export)")
            self.export_btn.on_click(lambda e: self._guard(lambda: self._in_thread(lambda: self._export(e.client)))(e))
        with gui.add_folder("Demonstration", expand_by_default=False):
            self.action = gui.add_dropdown("Action", ACTION_NAMES, initial_value=ACTION_NAMES[0])
            self.play_btn = gui.add_button("Play take", color="blue")
            self.keep_btn = gui.add_button("Keep take", color="green", disabled=True)
            self.discard_btn = gui.add_button("Discard take", disabled=True)
            self.custom = gui.add_text("Custom poses", "0, 90, 0, -60, 0, -30, 0; 30, 100, 0, -80, 0, -30, 0",
                                       hint="start; end robot poses in degrees (7 each, inside the training "
                                       "ranges): played there and back")
            self.custom_btn = gui.add_button("Play custom take")
            self.demo_md = gui.add_markdown("")
            self.operator_name = gui.add_text("Operator", "operator")
            self.calib_btn = gui.add_button("Calibrate this operator (8 takes)")
            self.play_btn.on_click(self._guard(lambda: self._play()))
            self.custom_btn.on_click(self._guard(lambda: self._play_custom()))
            self.keep_btn.on_click(self._guard(lambda: self._in_thread(self._keep)))
            self.discard_btn.on_click(self._guard(lambda: self._discard()))
            self.calib_btn.on_click(self._guard(lambda: self._calibrate()))
        with gui.add_folder("Retraining", expand_by_default=False):
            self.train_kind = gui.add_dropdown("Kind", TRAINING_KINDS)
            self.train_recs = gui.add_text("Recordings", "", hint="comma-separated ids; empty: every demonstration "
                                           "and calibration recording")
            self.train_steps = gui.add_number("Steps", DEFAULT_FINE_TUNE_STEPS, min=0, max=200_000, step=100,
                                              hint=f"optimiser steps: a mapper fine-tune's default is "
                                              f"{DEFAULT_FINE_TUNE_STEPS}; full: 0 = 500 epochs over the pairs")

            @self.train_kind.on_update
            def _(_: Any) -> None:  # show the default the chosen kind will use
                self.train_steps.value = DEFAULT_FINE_TUNE_STEPS if self.train_kind.value == "mapper" else 0
            self.auto = gui.add_checkbox("Activate automatically if better", False)
            self.train_btn = gui.add_button("Start retrain", color="blue")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.train_md = gui.add_markdown("no job")
            self.loss_plot = LossPlot(gui)
            self.accept_btn = gui.add_button("Accept new model", color="green", disabled=True)
            self.train_btn.on_click(self._guard(lambda: self._retrain()))
            self.accept_btn.on_click(self._guard(lambda: self._accept()))
        with gui.add_folder("Latency"):
            self.latency_md = gui.add_markdown("")
            self.latency_plot = LatencyPlot(gui)

    # -- access ---------------------------------------------------------------------------------------------
    def _on_connect(self, client: Any) -> None:
        """With an API token set, each browser proves it once in its own modal (never shared with the others:
        a shared GUI field would broadcast the token to every client). The e-stop needs no token."""
        if not self.token:
            return
        with client.gui.add_modal("API token required") as modal:
            client.gui.add_markdown("This console is reachable beyond loopback: enter the API token to use its "
                                    "controls. The E-STOP works without it.")
            field = client.gui.add_text("Token", "")
            ok = client.gui.add_button("Unlock")
            view_only = client.gui.add_button("View only (the E-STOP stays usable)", color="gray")
            view_only.on_click(lambda _: modal.close())

            @ok.on_click
            def _(_: Any) -> None:
                import secrets

                if secrets.compare_digest(str(field.value), self.token or ""):
                    self._authorised.add(client.client_id)
                    modal.close()
                else:
                    client.add_notification("wrong token", "the controls stay locked", color="red",
                                            auto_close_seconds=4.0)

    def authorised(self, client: Any) -> bool:
        return not self.token or (client is not None and client.client_id in self._authorised)

    def _guard(self, action: Any) -> Any:
        """A GUI callback that runs `action()` only for an authorised client."""
        def callback(event: Any) -> None:
            client = getattr(event, "client", None)
            if not self.authorised(client):
                if client is not None:
                    client.add_notification("locked", "enter the API token first (reload the page)", color="red",
                                            auto_close_seconds=4.0)
                return
            action()
        return callback

    # -- helpers ----------------------------------------------------------------------------------------------
    def _loop(self) -> asyncio.AbstractEventLoop | None:
        return getattr(self.service, "_loop", None)

    def _on_loop(self, fn: Any, *args: Any) -> None:
        loop = self._loop()
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(fn, *args)

    def _coro(self, coro: Any) -> Any:
        loop = self._loop()
        if loop is None or not loop.is_running():
            coro.close()
            return None
        return asyncio.run_coroutine_threadsafe(coro, loop)

    def _in_thread(self, fn: Any) -> None:
        threading.Thread(target=fn, daemon=True, name="console-action").start()

    def notify(self, title: str, body: str, color: str = "blue") -> None:
        for client in self.server.get_clients().values():
            try:
                client.add_notification(title, body, auto_close_seconds=6.0, color=color)
            except Exception:  # noqa: BLE001 - a client that went away
                pass

    def _error(self, what: str, exc: BaseException) -> None:
        log.warning("%s: %s", what, exc)
        self.notify(what, str(exc), "red")

    def _set(self, handle: Any, text: str) -> None:
        if self._texts.get(id(handle)) != text:
            self._texts[id(handle)] = text
            handle.content = text

    def _model_ids(self) -> list[str]:
        try:
            return [m["id"] for m in self.service.models.list()]
        except Exception:  # noqa: BLE001
            return []

    # -- model ------------------------------------------------------------------------------------------------
    def _activate(self, model_id: str) -> None:
        future = self._coro(self.service.activate(model_id))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("activation failed", f.exception()))

    def _rollback(self) -> None:
        previous = self.service.previous_model_id
        if not previous:
            self.notify("rollback", "no previous model to roll back to", "yellow")
            return
        self._activate(previous)

    # -- recording --------------------------------------------------------------------------------------------
    def _toggle_recording(self) -> None:
        try:
            if self.recording_id and self.recording_id in self.recordings.active:
                info = self.recordings.stop(self.recording_id)
                self.notify("recording stopped", f"{info['file']}: {sum(info['messages'].values())} messages")
                self.recording_id = None
            else:
                rec = self.recordings.start(self.recordings.unused_name(self.rec_name.value), self.rec_kind.value)
                self.recording_id = rec.id
        except Exception as exc:  # noqa: BLE001 - a bad name is shown, not raised into viser
            self._error("recording", exc)

    def _export(self, client: Any) -> None:
        try:
            newest = next((r for r in self.recordings.store.list()
                           if r["kind"] in EPISODE_KINDS and r["id"] not in self.recordings.active), None)
            if newest is None:
                raise ValueError("no stopped teleoperation or demonstration recording to export")
            path = self.recordings.store.path_of(newest["id"])
            data, filename = export_archive([path], f"{newest['id']}-lerobot", robot=self.service.description.name)
            client.send_file_download(filename, data)
            self.notify("exported", f"{filename}: {len(data) // 1024} KiB")
        except Exception as exc:  # noqa: BLE001 - shown, not raised into viser
            self._error("export", exc)

    # -- demonstration ----------------------------------------------------------------------------------------
    def _play(self) -> None:
        future = self._coro(self.demos.play(self.action.value))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("take failed", f.exception()))

    @staticmethod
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

    def _play_custom(self) -> None:
        try:
            poses = self.parse_poses(self.custom.value)
        except ValueError as exc:
            self._error("custom poses", exc)
            return
        future = self._coro(self.demos.play(via_deg=poses))
        if future is not None:
            future.add_done_callback(lambda f: f.exception() and self._error("take failed", f.exception()))

    def _keep(self) -> None:
        try:
            kept = self.demos.keep()
            self.notify("take kept", f"{kept['pairs']} pairs in {kept['id']}", "green")
        except Exception as exc:  # noqa: BLE001
            self._error("keep failed", exc)

    def _discard(self) -> None:
        try:
            self.demos.discard()
        except ValueError as exc:
            self._error("discard", exc)

    def _calibrate(self) -> None:
        if self.calibration is not None and self.calibration.state in ("playing", "training"):
            self.notify("calibration", "a calibration is already running", "yellow")
            return
        self.calibration = Calibration(self.service, self.operator_name.value or "operator")
        future = self._coro(self.calibration.run())
        if future is not None:
            def done(f: Any) -> None:
                if f.exception():
                    self._error("calibration failed", f.exception())
                else:
                    self.job_id = f.result()
            future.add_done_callback(done)

    # -- retraining -------------------------------------------------------------------------------------------
    def _retrain(self) -> None:
        try:
            recs = [r.strip() for r in self.train_recs.value.split(",") if r.strip()]
            if not recs:
                recs = [s["id"] for s in self.recordings.store.list()
                        if s.get("kind") in ("demonstration", "calibration") and s["messages"].get("/demo/pair")]
            if not recs:
                raise ValueError("no demonstration recordings yet: keep a few takes first")
            steps = int(self.train_steps.value) or None
            self.job_id = start_retrain(self.service, self.recordings.store, recs, kind=self.train_kind.value,
                                        steps=steps).id
            self.notify("retraining", f"job {self.job_id} on {len(recs)} recording(s)")
        except Exception as exc:  # noqa: BLE001
            self._error("retrain not started", exc)

    def _accept(self) -> None:
        job = self.service.training.jobs.get(self.job_id or "")
        if job is not None and job.bundle_id:
            self._activate(job.bundle_id)

    @staticmethod
    def range_text(out_of_range: dict[str, float]) -> str:
        """The status line's warning when the last target clamped operator angles to the model's range."""
        if not out_of_range:
            return ""
        parts = ", ".join(f"{MOTION_NAMES.get(k, k)} {v:+.1f} deg" for k, v in out_of_range.items())
        return f"<br/>**OUTSIDE THE MODEL'S RANGE** (held at its edge): {parts}"

    @staticmethod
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

    # -- periodic ---------------------------------------------------------------------------------------------
    def refresh(self) -> None:
        s = self.service
        safety = s.safety
        active = s.active
        state = "E-STOP LATCHED" if safety.estopped else ("holding" if safety.holding else "running")
        mode = s.mode
        self._set(self.status, f"**{state}** - mode *{mode}* - model `{active.id if active else 'none'}`"
                               + self.range_text(s.live.snapshot.out_of_range))
        src = s.live.source
        err = f"<br/>last error: {src.last_error}" if src.last_error else ""
        self._set(self.source, f"{'connected' if src.connected else '**not connected**'}"
                               f"{' (' + src.name + ')' if src.name else ''}<br/>"
                               f"{src.rate_hz():.0f} frames/s, last frame {_fmt_age(src.age_s())} ago<br/>"
                               f"{src.frames} frames, {src.errors} errors{err}")
        metrics = (active.metadata.get("metrics") if active else None) or {}
        mae = metrics.get("pipeline_joint_mae_deg")
        self._set(self.model_md, f"active `{active.id if active else 'none'}`"
                                 f"{f' - joint MAE {mae:.2f} deg' if isinstance(mae, int | float) else ''}<br/>"
                                 f"previous `{s.previous_model_id or '-'}`")
        ids = self._model_ids() or ["(none)"]
        if tuple(ids) != tuple(self.model_choice.options):
            self.model_choice.options = ids
        self.rollback_btn.disabled = not s.previous_model_id
        self._refresh_recording()
        self._refresh_demo()
        self._refresh_training()
        lat = list(s.live.latency_us)
        if lat:
            recent = sorted(lat[-300:])
            self._set(self.latency_md, f"server latency p50 {recent[len(recent) // 2]} us, "
                                       f"p99 {recent[min(len(recent) - 1, int(len(recent) * 0.99))]} us")
            self.latency_plot.set(lat)
        self._events()

    def _refresh_recording(self) -> None:
        rec = self.recordings.active.get(self.recording_id or "")
        if rec is None:
            self.recording_id = None
            self.rec_btn.label = "Start recording"
            self._set(self.rec_md, "not recording")
        else:
            self.rec_btn.label = "Stop recording"
            n = sum(rec.counts.values())
            self._set(self.rec_md, f"**recording** `{rec.id}` - {rec.info()['duration_s']:.0f} s, {n} messages"
                                   f"{f', {rec.dropped} dropped' if rec.dropped else ''}")

    def _refresh_demo(self) -> None:
        d = self.demos
        self.play_btn.disabled = self.custom_btn.disabled = d.state == "playing"
        self.keep_btn.disabled = self.discard_btn.disabled = d.state != "review"
        calib = ""
        if self.calibration is not None:
            calib = f"<br/>calibration: {self.calibration.message}"
        self._set(self.demo_md, f"{d.message}<br/>{len(d.kept)} take(s) kept this session{calib}")

    def _refresh_training(self) -> None:
        job = self.service.training.jobs.get(self.job_id or "")
        if job is None:
            return
        self.progress.value = float(job.progress) * 100.0
        self.loss_plot.set(job.losses)
        text = f"job `{job.id}` ({job.kind}): **{job.state}**, step {job.step}"
        if job.error:
            text += f"<br/>{job.error}"
        self.accept_btn.disabled = True
        if job.state == "succeeded" and job.bundle_id:
            better, why = self.better(job.metrics)
            active = self.service.active
            is_active = active is not None and active.id == job.bundle_id
            text += f"<br/>new bundle `{job.bundle_id}`: {why}{' (active)' if is_active else ''}"
            self.accept_btn.disabled = is_active
            if job.id not in self._offered:
                self._offered.add(job.id)
                if self.auto.value and better:
                    self._activate(job.bundle_id)
                    self.notify("new model activated", why, "green")
                else:
                    self.notify("new model ready", f"{job.bundle_id}: {why}. Accept it to activate.", "blue")
        self._set(self.train_md, text)

    def _events(self) -> None:
        for msg in list(self.service.live.events):
            t = msg.get("t") or 0.0
            if t <= self._seen_event_t:
                continue
            self._seen_event_t = t
            kind = msg.get("kind", "")
            if kind in NOTIFY:
                self.notify(kind.replace("_", " "), msg.get("detail") or "", NOTIFY[kind])
