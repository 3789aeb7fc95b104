"""The messages between the service's process and the scene's process (a `multiprocessing` pipe, pickled).

Service -> scene: `SceneSnapshot` (the latest target, `FEED_HZ`, only when it changed), `Trail` (the tool's
recent positions, `TRAIL_HZ`), `PanelState` (what the panel shows, `PANEL_HZ`), `Workcell` (the workcell, when
it was replaced), `Notify` (a notification for every browser), `Download` (a file for one browser) and `Stop`. Scene -> service: `Ready` (Viser's port, once), `Command` (a click in the panel) and
`SceneStats` (its render rate and lag, once a second).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

FEED_HZ = 30.0
TRAIL_HZ = 10.0
PANEL_HZ = 4.0


class SceneSnapshot(NamedTuple):
    t: float  # time.perf_counter() of the target in the service's process (CLOCK_MONOTONIC: one clock for both)
    seq: int
    q: np.ndarray | None  # (7,) rad, sent after the safety filter
    q_raw: np.ndarray | None  # (7,) rad, the model's output
    angles: np.ndarray | None  # (12,) deg, the operator's last accepted frame
    tool_xyz: np.ndarray | None = None
    safety: tuple[str, ...] = ()
    q_measured: np.ndarray | None = None  # (7,) rad, the arm as measured when the target was sent


class Workcell(NamedTuple):
    scene: Any  # app.robots.workcell.Scene, sent when the service's scene is replaced


class Download(NamedTuple):
    client_id: int  # the browser that asked (Viser's client id)
    filename: str
    data: bytes


class Trail(NamedTuple):
    points: np.ndarray  # (n, 3) float32, the robot's base frame


class Notify(NamedTuple):
    title: str
    body: str
    color: str = "blue"


class Ready(NamedTuple):
    port: int


class Stop(NamedTuple):
    reason: str = "service stopping"


class Command(NamedTuple):
    name: str  # one of COMMANDS
    args: dict[str, Any] = {}
    client_id: int | None = None  # the browser that clicked (an export's download goes to it alone)


#: The panel's commands and the `PanelActions` method each one runs (its keyword arguments: `Command.args`).
COMMANDS: dict[str, str] = {
    "estop": "estop", "reset": "reset", "activate": "activate", "rollback": "rollback",
    "toggle_recording": "toggle_recording", "play": "play", "play_custom": "play_custom", "keep": "keep",
    "discard": "discard", "calibrate": "calibrate", "retrain": "retrain", "accept": "accept",
    "export": "export", "set_scene": "set_scene", "load_scene": "load_scene",
}


class SceneStats(NamedTuple):
    frames: int  # scene updates rendered so far
    rate_hz: float  # over the last second
    mean_ms: float  # wall-clock time of one render (its CPU time plus any wait for the CPU or the GIL)
    robot_updates: int  # writes of the robot's joints (no write when nothing changed)
    lag_ms_p50: float  # rendered time minus the target's time, over the last renders
    lag_ms_p99: float
    lag_ms_max: float
    cpu_ms: float = 0.0  # the render thread's own CPU time per render: its cost, whatever else runs

    def public(self) -> dict[str, float]:
        return {k: (round(v, 2) if isinstance(v, float) else v) for k, v in self._asdict().items()}


class RecordingChoice(NamedTuple):
    """One stored recording as the retraining folder lists it (a checkbox)."""

    id: str  # the recording's id (file stem): what a retrain is given
    label: str  # its name, kind and length
    pairs: int  # its demonstration pairs (/demo/pair): a retrain trains on these, so 0 cannot be picked


@dataclass
class PanelState:
    """Every text and switch of the panel, worded by `PanelActions.state()`; the scene's panel only shows it."""

    status_md: str = "starting..."
    source_md: str = ""
    model_md: str = ""
    model_ids: tuple[str, ...] = ("(none)",)
    rollback_disabled: bool = True
    rec_label: str = "Start recording"
    rec_md: str = "not recording"
    play_disabled: bool = False
    keep_disabled: bool = True
    demo_md: str = ""
    progress: float | None = None  # None: no job shown
    losses: list[dict[str, float]] | None = None
    train_md: str | None = None
    accept_disabled: bool = True
    recordings: tuple[RecordingChoice, ...] = ()  # the stopped stored recordings, newest first
    latency_md: str = ""
    latency: list[int] = field(default_factory=list)
