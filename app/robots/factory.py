"""Build a robot driver by kind: the one place that knows which drivers exist.

    make_driver()                              # SimGen3, real-time, Gen3
    make_driver("sim", realtime=False)         # stepped by the caller (tests, data generation)
    make_driver("sim", robot="panda")          # the same simulation for another described arm
    make_driver("mujoco")                      # MujocoGen3: the Gen3 with mass, gravity, servos and contact
    make_driver("ros2", settings=settings)     # Ros2Arm: the real arm behind ros2_kortex, over DDS

A kind takes the keywords it knows: `control_rate_hz` drives a simulation's own loop (a real arm has its own),
`settings` (an `app.core.config.Settings`; default: read from the environment) gives `ros2` its `ros2_*` fields.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from app.core.config import Settings
from app.core.errors import EmbodyError
from app.robots.description import get_robot
from app.robots.driver import RobotDriver
from app.robots.sim import SimGen3


class UnknownDriverError(EmbodyError, ValueError):
    """A driver kind that is not registered; the message lists the ones that are."""


def _sim(robot: str, scene: Any = None, settings: Settings | None = None, **kw: Any) -> RobotDriver:
    return SimGen3(get_robot(robot), **kw)  # kinematic: it touches nothing, and has no settings of its own


def _mujoco(robot: str, scene: Any = None, settings: Settings | None = None, **kw: Any) -> RobotDriver:
    from app.robots.mujoco_sim import MujocoGen3

    return MujocoGen3(get_robot(robot), scene=scene, **kw)


def _ros2(robot: str, scene: Any = None, settings: Settings | None = None, control_rate_hz: float | None = None,
          **kw: Any) -> RobotDriver:  # the real arm runs its own controller: control_rate_hz is a simulation's
    from app.robots.ros2_driver import Ros2Arm
    from app.robots.ros2_link import Ros2ArmConfig

    config = Ros2ArmConfig.from_settings(settings if settings is not None else Settings())
    return Ros2Arm(get_robot(robot), config=config, **kw)


DRIVERS: dict[str, Callable[..., RobotDriver]] = {"sim": _sim, "mujoco": _mujoco, "ros2": _ros2}
#: The kinds whose arm lives in the driver itself: a new driver takes `initial_q` (where the last one left it).
SIMULATED_DRIVERS = frozenset({"sim", "mujoco"})
#: The robots a kind can drive, where it cannot drive every described arm.
DRIVER_ROBOTS: dict[str, frozenset[str]] = {"mujoco": frozenset({"gen3"})}


def check_driver(kind: str, robot: str) -> None:
    """Raise what `make_driver(kind, robot)` would for a kind that does not exist or cannot drive `robot`,
    without building anything (the service checks before it starts the servo loop's process)."""
    if kind not in DRIVERS:
        raise UnknownDriverError(f"unknown driver kind {kind!r}; kinds: {', '.join(DRIVERS)}")
    get_robot(robot)  # an unknown robot lists the ones there are
    allowed = DRIVER_ROBOTS.get(kind)
    if allowed is not None and robot not in allowed:
        raise EmbodyError(f"driver {kind!r} drives {', '.join(sorted(allowed))} only, not {robot!r}")


def driver_kinds() -> tuple[str, ...]:
    return tuple(DRIVERS)


def make_driver(kind: str = "sim", robot: str = "gen3", scene: Any = None, **kw: Any) -> RobotDriver:
    """A new, not yet connected driver of `kind` for the described `robot`; `scene` (an `app.robots.workcell.Scene`)
    is what a physical driver touches; `kw` go to its constructor."""
    try:
        factory = DRIVERS[kind]
    except KeyError:
        raise UnknownDriverError(f"unknown driver kind {kind!r}; kinds: {', '.join(DRIVERS)}") from None
    return factory(robot, scene=scene, **kw)
