"""What the web process and the servo loop's process say to each other (app/servo/channel.py carries it).

Frames go as a fixed binary record (`FRAME`); targets come back as the JSON text `/ws/robot` sends
(`TargetMessage`, built once, in the servo's process); everything else is one of the dataclasses below, pickled
(both ends are embody's own processes; nothing a user sends is ever unpickled here).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.core.config import Settings
from app.learning.folded import FoldedPipeline
from app.robots.workcell import Scene

#: An operator frame: seq, the web process's receipt time (perf_counter_ns), the sender's t (NaN: none), 12 deg.
FRAME = struct.Struct("<qqd12d")


def pack_frame(seq: int, recv_ns: int, t: float | None, angles: Any) -> bytes:
    return FRAME.pack(seq, recv_ns, math.nan if t is None else t, *angles)


def unpack_frame(data: bytes) -> tuple[int, int, float | None, np.ndarray]:
    values = FRAME.unpack(data)
    t = values[2]
    return values[0], values[1], None if t != t else t, np.array(values[3:], dtype=np.float64)


# -- from the web process -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Model:
    """A model to map frames with: its bundle id and its folded pipeline (app/learning/folded.py)."""

    id: str
    pipeline: FoldedPipeline


@dataclass(frozen=True)
class Start:
    """The first message: how to build the loop. `initial_q`: a simulated arm's pose to start from (where the
    last loop left it, after a restart); `estopped`: the e-stop was latched before (a restart keeps it)."""

    settings: Settings
    scene: Scene
    model: Model | None = None
    initial_q: tuple[float, ...] | None = None
    estopped: bool = False
    estop_reason: str = ""


@dataclass(frozen=True)
class Direct:
    """A joint target from the console itself (a demonstration), through the same filter as frames."""

    q: tuple[float, ...]
    source: str = "demonstration"


@dataclass(frozen=True)
class EStop:
    reason: str = "operator"
    sent_ns: int = 0  # when the web process sent it (perf_counter_ns): the `estop` event says how long it took


@dataclass(frozen=True)
class Request:
    """A command the web process waits on: answered by a `Reply` with the same `id`."""

    id: int


@dataclass(frozen=True)
class Reset(Request):
    pass


@dataclass(frozen=True)
class Activate(Request):
    model: Model | None = None


@dataclass(frozen=True)
class PrepareScene(Request):
    """Build what a new workcell needs (a physics arm's model, off the tick thread); swapped in by `CommitScene`
    with the same id, or dropped by `DiscardScene`."""

    scene: Scene | None = None


@dataclass(frozen=True)
class CommitScene(Request):
    prepared: int = 0  # the `PrepareScene`'s id


@dataclass(frozen=True)
class DiscardScene(Request):
    prepared: int = 0


@dataclass(frozen=True)
class Stop:
    """Hold, disconnect the driver and end the process."""


# -- from the servo loop's process ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Reply:
    id: int
    error: str | None = None  # None: done
    kind: str = ""  # the error's class, for the web process's answer (e.g. "SceneModelError")


@dataclass(frozen=True)
class Event:
    """An event for `/ws/robot`, recordings and the console: `{"type": "event", "kind", "detail", **extra}`."""

    kind: str
    detail: str
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Status:
    """The loop's state, sent at `STATUS_HZ` and after every change of its safety state."""

    tick: int
    rate_hz: float
    late_us: dict[str, float]  # p50, p99, max over the last `LATENESS_WINDOW_S`
    overruns: int  # ticks skipped because the loop fell more than a period behind
    armed: bool
    estopped: bool
    estop_reason: str
    holding: bool
    ready: bool  # the driver knows the arm's state (a link driver: a fresh state arrived)
    last_command: tuple[float, ...]
    target: tuple[float, ...] | None  # the held target the command follows (the model's output), None: none
    measured: dict[str, Any]  # the driver's measured state: t, q, dq, tool, tau, contacts
    q_target: tuple[float, ...]  # the last target the driver accepted
    frames: dict[str, int]  # used, superseded (a newer one came in the same tick), targets
    link: dict[str, Any] | None  # the driver's link status (a real arm's), None: no link
    model: str | None
    collision: dict[str, Any] | None  # what the guard checks: {"objects": workcell names, "entries": pairs}; None: off


@dataclass(frozen=True)
class Ready:
    """Sent once the loop is built, compiled and (where permitted) raised, before its first tick."""

    pid: int
    rate_hz: float
    realtime: dict[str, Any]  # the priority asked for and what was granted
    driver: str  # the driver's class, e.g. "MujocoGen3"
    status: Status


STATUS_HZ = 50.0
LATENESS_WINDOW_S = 10.0
