"""The robot driver interface: what every arm (simulated or real) offers the teleoperation pipeline.

Modelled on LeRobot's `Robot`: connect, read the state, send a joint target and get back what was actually
sent, disconnect. Drivers never see raw model output: the safety filter (`app.robots.safety`) sits between
every source of targets and every driver. A real Kinova Kortex driver fits behind the same interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from app.core.errors import EmbodyError
from app.robots.description import RobotDescription
from app.robots.workcell import Scene


class SceneModelError(EmbodyError, ValueError):
    """A workcell a driver cannot take as its surroundings (the message says why)."""


@dataclass(frozen=True)
class ToolPose:
    xyz: tuple[float, float, float]  # m, in the base frame
    quat_wxyz: tuple[float, float, float, float]


@dataclass(frozen=True)
class Contact:
    """A link of the arm touching something in its work cell."""

    link: str  # the arm's link
    other: str  # what it touches (the work cell's name for it, e.g. "table")
    position: tuple[float, float, float]  # m, in the base frame
    depth: float  # m, how far the two interpenetrate
    force: float  # N, the normal force


@dataclass(frozen=True)
class RobotState:
    """A snapshot of the arm."""

    t: float  # s, the driver's monotonic clock (time.monotonic() for live drivers)
    q: np.ndarray  # (dof,) rad, measured joint positions
    dq: np.ndarray  # (dof,) rad/s, measured joint velocities
    q_target: np.ndarray  # (dof,) rad, the last target the driver accepted
    tool: ToolPose  # the tool pose of the measured joints
    tau: np.ndarray | None = None  # (dof,) N m, the applied joint torques (None: the driver has no dynamics)
    contacts: tuple[Contact, ...] = ()  # the arm's contacts with its surroundings (drivers that sense them)

    def record(self) -> dict[str, Any]:
        """The measured part as JSON-ready lists: {t, q, dq, tool: {xyz, quat_wxyz}} (the /robot/state channel
        of recordings and the start of `GET /api/robot/state`)."""
        return {"t": self.t, "q": self.q.tolist(), "dq": self.dq.tolist(),
                "tool": {"xyz": list(self.tool.xyz), "quat_wxyz": list(self.tool.quat_wxyz)}}


@dataclass(frozen=True)
class DriverEvent:
    """Something the driver's link did that the operator must hear of (`take_events`).

    The servo loop publishes it on /ws/robot as {"type": "event", "kind": kind, "detail": detail, **extra};
    `latch`: it also latches the e-stop with `detail` as the reason (a fault only a reset clears)."""

    kind: str
    detail: str
    latch: bool = False
    extra: dict[str, Any] = field(default_factory=dict)  # JSON-ready


class RobotDriver(ABC):
    """A robot arm. Use as a context manager: `with SimGen3() as robot: ...`.

    The servo loop (app/servo/loop.py) calls, every tick: `take_events()`, then, when `ready()` and the e-stop
    is not latched, `send_target(filtered q)`; `read_state()` for what it publishes. On an e-stop it calls
    `hold()` once and sends nothing more; on a reset `clear()`, then it re-arms from `read_state().q` (a soft
    start from the measured pose) only if `ready()`."""

    description: RobotDescription
    #: Hz: the servo loop's tick rate for this driver unless `--servo-rate` says otherwise
    servo_rate_hz: float = 250.0

    @abstractmethod
    def connect(self) -> None:
        """Open the connection (start the control loop for a simulation)."""

    @abstractmethod
    def disconnect(self) -> None:
        """Stop commanding and close; safe to call twice."""

    @property
    @abstractmethod
    def is_connected(self) -> bool: ...

    @abstractmethod
    def read_state(self) -> RobotState:
        """The latest measured state. Raises `DeviceNotConnectedError` when not connected."""

    @abstractmethod
    def send_target(self, q: np.ndarray) -> np.ndarray:
        """Command joint positions (rad); returns what was actually sent to the arm (after the driver's own
        clipping to its hard limits). Raises `DeviceNotConnectedError` when not connected."""

    def ready(self) -> bool:
        """Whether the arm's state is known, so commands may be sent (a link driver: False until its first
        fresh state, and while it is stale)."""
        return self.is_connected

    def link_status(self) -> dict[str, Any] | None:
        """A driver with a link to a real controller: its health (JSON-ready) for `GET /api/health` and the
        console; None: no link."""
        return None

    def take_events(self) -> list[DriverEvent]:
        """The events since the last call, oldest first."""
        return []

    def hold(self) -> np.ndarray:
        """The e-stop: hold the arm where it is now; returns the position held. Simulated arms hold their
        last target (what the safety filter last sent); a link driver holds where the arm is measured."""
        return self.send_target(self.read_state().q_target)

    def clear(self) -> None:  # noqa: B027 - nothing to clear unless the driver has a link
        """The operator's reset: clear a latched link fault so commands may flow again once the state is fresh."""

    def prepare_scene(self, scene: Scene) -> Callable[[], None]:
        """Make ready to take `scene` (the workcell) as the arm's surroundings and return what swaps it in
        (`SceneModelError` when it cannot).

        Two phases, so that the caller can commit the scene everywhere or nowhere: this one may raise (the driver
        unchanged), the returned swap does not. A driver that touches nothing (a kinematic simulation) has
        nothing to swap; a physical one rebuilds what it collides with."""
        return _nothing

    def __enter__(self) -> RobotDriver:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.disconnect()


def _nothing() -> None:
    pass
