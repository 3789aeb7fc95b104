"""The console's GUI panel (Viser), in the scene's process: e-stop and reset on top, then source, model,
recording, demonstration, retraining and latency folders.

It holds widgets only. A click becomes a `Command` sent to the service's process (`send`), where
`app/console/panel_actions.py` runs it; `apply(state)` shows the `PanelState` that side words a few times a
second, writing a widget only when its value changed. Beyond loopback the scene is reachable only through the
app's `/scene/` proxy, which needs the API token, so every browser that sees the panel may use it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from app.console.panel_actions import range_text
from app.console.plots import LatencyPlot, LossPlot
from app.console.protocol import Command, Download, Notify, PanelState, RecordingChoice
from app.learning.jobs import DEFAULT_FINE_TUNE_STEPS, TRAINING_KINDS
from app.operator.actions import ACTION_NAMES
from app.recording.topics import RECORDING_KINDS

log = logging.getLogger("embody.console")

NO_RECORDINGS = "no stored recordings yet: keep a demonstration take or calibrate"
PICK_RECORDINGS = "tick the recordings to train on; none ticked: every demonstration and calibration recording"


class Panel:
    def __init__(self, server: Any, send: Callable[[Command], None]) -> None:
        self.server = server
        self.send = send
        self._texts: dict[int, Any] = {}
        gui = server.gui
        gui.configure_theme(control_layout="fixed", control_width="large", dark_mode=False, show_logo=False)

        def click(name: str, args: Callable[[], dict] | None = None) -> Callable[[Any], None]:
            def callback(event: Any) -> None:
                client = getattr(event, "client", None)
                self.send(Command(name, args() if args else {}, getattr(client, "client_id", None)))
            return callback

        # Always visible: e-stop and reset, and one status line.
        self.estop = gui.add_button("E-STOP", color="red", icon=None, hint="latch the e-stop: the robot holds")
        self.reset = gui.add_button("Reset (clear e-stop)", color="green")
        self.status = gui.add_markdown("starting...")
        self.estop.on_click(click("estop"))
        self.reset.on_click(click("reset"))

        with gui.add_folder("Source"):
            self.source = gui.add_markdown("")
        with gui.add_folder("Model"):
            self.model_md = gui.add_markdown("")
            self.model_choice = gui.add_dropdown("Stored bundles", ["(none)"])
            self.activate_btn = gui.add_button("Activate selected")
            self.rollback_btn = gui.add_button("Roll back to previous", color="orange")
            self.activate_btn.on_click(click("activate", lambda: {"model_id": self.model_choice.value}))
            self.rollback_btn.on_click(click("rollback"))
        with gui.add_folder("Recording"):
            self.rec_name = gui.add_text("Name", "session")
            self.rec_kind = gui.add_dropdown("Kind", RECORDING_KINDS)
            self.rec_btn = gui.add_button("Start recording", color="red")
            self.rec_md = gui.add_markdown("not recording")
            self.rec_btn.on_click(click("toggle_recording", lambda: {"name": self.rec_name.value,
                                                                     "kind": self.rec_kind.value}))
            self.export_btn = gui.add_button("Export newest as LeRobot dataset",
                                             hint="the newest teleoperation or demonstration recording, downloaded "
                                                  "as a zip (POST /api/recordings/{id}/export)")
            self.export_btn.on_click(click("export"))
            self.export_bag_btn = gui.add_button("Export newest as ROS 2 bag",
                                                 hint="the newest recording of any kind, downloaded as a zip of a "
                                                      "ROS 2 bag for ros2 bag play and RViz (POST "
                                                      "/api/recordings/{id}/export with format ros2bag)")
            self.export_bag_btn.on_click(click("export", lambda: {"format": "ros2bag"}))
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
            self.calib_btn = gui.add_button("Calibrate this operator (takes, then a fine-tune)")
            self.play_btn.on_click(click("play", lambda: {"action": self.action.value}))
            self.custom_btn.on_click(click("play_custom", lambda: {"poses": self.custom.value}))
            self.keep_btn.on_click(click("keep"))
            self.discard_btn.on_click(click("discard"))
            self.calib_btn.on_click(click("calibrate", lambda: {"operator": self.operator_name.value}))
        with gui.add_folder("Retraining", expand_by_default=False):
            self.train_kind = gui.add_dropdown("Kind", TRAINING_KINDS)
            # One checkbox per stored recording (name, kind, length, pairs), rebuilt when the stored ones change.
            self.train_recs_folder = gui.add_folder("Recordings to train on")
            with self.train_recs_folder:
                self.train_recs_md = gui.add_markdown(NO_RECORDINGS)
            self.train_recs: dict[str, Any] = {}  # recording id -> its checkbox, newest first
            self._choices: tuple[RecordingChoice, ...] = ()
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
            self.train_btn.on_click(click("retrain", lambda: {
                "kind": self.train_kind.value, "recordings": self.picked(),
                "steps": int(self.train_steps.value or 0), "auto": bool(self.auto.value)}))
            self.accept_btn.on_click(click("accept"))
        with gui.add_folder("Latency"):
            self.latency_md = gui.add_markdown("")
            self.latency_plot = LatencyPlot(gui)

    def picked(self) -> list[str]:
        """The ids of the recordings ticked for a retrain, in the order the panel lists them."""
        return [rec_id for rec_id, box in self.train_recs.items() if box.value]

    def _show_recordings(self, choices: tuple[RecordingChoice, ...]) -> None:
        """Rebuild the checkboxes for `choices`, keeping the ticks of the recordings still listed."""
        ticked = set(self.picked())
        old = self.train_recs
        boxes: dict[str, Any] = {}
        with self.train_recs_folder:
            for choice in choices:
                boxes[choice.id] = self.server.gui.add_checkbox(
                    choice.label, choice.id in ticked and choice.pairs > 0, disabled=choice.pairs == 0,
                    hint=choice.id if choice.pairs else f"{choice.id}: no demonstration pairs to train on")
        self.train_recs, self._choices = boxes, choices
        for box in old.values():
            box.remove()
        self.train_recs_md.content = PICK_RECORDINGS if choices else NO_RECORDINGS

    #: The status line's out-of-range warning, worded on the service's side (`PanelState.status_md`).
    range_text = staticmethod(range_text)

    def notify(self, note: Notify) -> None:
        for client in self.server.get_clients().values():
            try:
                client.add_notification(note.title, note.body, auto_close_seconds=6.0, color=note.color)
            except Exception:  # noqa: BLE001 - a client that went away
                pass

    def download(self, file: Download) -> None:
        """Hand one browser the file it asked for (an export); gone meanwhile: nothing to do."""
        client = self.server.get_clients().get(file.client_id)
        if client is not None:
            client.send_file_download(file.filename, file.data)

    def _set(self, handle: Any, attr: str, value: Any) -> None:
        key = id(handle) * 31 + hash(attr)
        if self._texts.get(key, object()) != value:
            self._texts[key] = value
            setattr(handle, attr, value)

    def apply(self, st: PanelState) -> None:
        """Show what the service's side worded; widgets whose value did not change are not written."""
        self._set(self.status, "content", st.status_md)
        self._set(self.source, "content", st.source_md)
        self._set(self.model_md, "content", st.model_md)
        if tuple(st.model_ids) != tuple(self.model_choice.options):
            self.model_choice.options = st.model_ids
        self._set(self.rollback_btn, "disabled", st.rollback_disabled)
        self._set(self.rec_btn, "label", st.rec_label)
        self._set(self.rec_md, "content", st.rec_md)
        self._set(self.play_btn, "disabled", st.play_disabled)
        self._set(self.custom_btn, "disabled", st.play_disabled)
        self._set(self.keep_btn, "disabled", st.keep_disabled)
        self._set(self.discard_btn, "disabled", st.keep_disabled)
        self._set(self.demo_md, "content", st.demo_md)
        if st.progress is not None:
            self._set(self.progress, "value", st.progress)
        if st.losses is not None:
            self.loss_plot.set(st.losses)
        if st.train_md is not None:
            self._set(self.train_md, "content", st.train_md)
        self._set(self.accept_btn, "disabled", st.accept_disabled)
        if tuple(st.recordings) != self._choices:
            self._show_recordings(tuple(st.recordings))
        if st.latency_md:
            self._set(self.latency_md, "content", st.latency_md)
            self.latency_plot.set(st.latency)
