"""`MujocoGen3`: the Gen3 as a physics simulation (MuJoCo), behind the same `RobotDriver` interface as `SimGen3`.

The model (`app.robots.mjcf_builder`) has Kinova's link inertias, Menagerie's position servos with their gains
and torque limits, gravity, joint damping and the work cell as contact geometry (Coulomb friction that holds,
without the soft model's creep), integrated implicit-fast at `physics_rate_hz` (1 kHz). A target sets the
servos' set-points; what `read_state` reports is measured: joint positions and velocities, the servo torques,
the tool pose of the measured joints and the arm's contacts with the work cell, so the command and the state
differ as on a real arm (servo lag, sag under gravity, a table in the way).

The two clocks, the connection and the input checks are `app.robots.simulated.SimulatedArm`'s, as `SimGen3`'s:
real time, a thread that wakes at `control_rate_hz` and integrates the physics steps due since its last wake in
one `mj_step` call (MuJoCo releases the GIL while it integrates), so the service's event loop is not held for
the physics; stepped (tests, benchmarks), nothing moves until the caller runs `step(n)` (n physics steps).

Thread-safe: the physics thread alone touches MuJoCo's data; `send_target` and `read_state` only exchange small
arrays with it under one lock, never waiting for an integration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from app.core.errors import EmbodyError
from app.robots import gen3
from app.robots.description import RobotDescription, get_robot
from app.robots.driver import Contact, RobotState, SceneModelError
from app.robots.mjcf_builder import CELL_PREFIX, build_gen3_mjcf, cell_from_scene
from app.robots.simulated import SimulatedArm, check_rate, tool_pose
from app.robots.workcell import Scene, default_scene

#: Physics steps the real-time loop may fall behind and still catch up (beyond that it skips them, as SimGen3).
MAX_CATCH_UP_STEPS = 50


@dataclass(frozen=True)
class _World:
    """One built model of the arm on its workcell: what the physics thread swaps in whole."""

    scene: Scene
    model: mujoco.MjModel
    data: mujoco.MjData
    site: int  # the tool site's id
    cell_geoms: dict[int, str]  # geom id -> the workcell object's name


@dataclass
class _Measured:
    """What the physics thread publishes after each batch of steps (replaced whole, under the lock)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    pose: np.ndarray  # (7,) xyz, then the quaternion w, x, y, z
    contacts: tuple[Contact, ...]


class MujocoGen3(SimulatedArm):
    """A Kinova Gen3 with mass, gravity, position servos and contact (MuJoCo)."""

    catch_up_steps = MAX_CATCH_UP_STEPS
    after_stall_steps = MAX_CATCH_UP_STEPS
    thread_name = "MujocoGen3-physics"
    servo_rate_hz = 1000.0  # its physics steps at 1 kHz

    def __init__(
        self,
        description: RobotDescription | None = None,
        *,
        control_rate_hz: float = 250.0,
        physics_rate_hz: float = 1000.0,
        initial_q: np.ndarray | None = None,
        realtime: bool = True,
        scene: Scene | None = None,
    ) -> None:
        description = description if description is not None else get_robot("gen3")
        if description.name != "gen3":
            raise EmbodyError(f"MujocoGen3 models the Kinova Gen3 only, not {description.name!r}; "
                              "use the kinematic driver ('sim') for other arms")
        control_rate_hz = check_rate("control_rate_hz", control_rate_hz)
        physics_rate_hz = check_rate("physics_rate_hz", physics_rate_hz)
        if physics_rate_hz < 500.0:
            raise ValueError(f"physics_rate_hz must be at least 500 Hz for stable servos, got {physics_rate_hz}")
        super().__init__(description, step_rate_hz=physics_rate_hz, realtime=realtime,
                         wake_rate_hz=min(control_rate_hz, physics_rate_hz))
        self.physics_rate_hz = physics_rate_hz
        self.control_rate_hz = self.wake_rate_hz  # thread wakes per second
        self._use(self._build(default_scene() if scene is None else scene))
        self._pending_reset: np.ndarray | None = None  # a reset for the physics thread to apply
        self._pending_world: _World | None = None  # a rebuilt model for the physics thread to swap in
        self._target = self._rest_q(initial_q, "initial_q")
        self._measured = self._place(self._target, 0.0)

    # -- RobotDriver ----------------------------------------------------------------------------------------------
    def read_state(self) -> RobotState:
        with self._lock:
            if not self._connected:
                raise self._not_connected()
            m, target = self._measured, self._target
        return RobotState(t=m.t, q=m.q.copy(), dq=m.dq.copy(), q_target=target.copy(), tool=tool_pose(m.pose.tolist()),
                          tau=m.tau.copy(), contacts=m.contacts)

    def send_target(self, q: np.ndarray) -> np.ndarray:
        """Set the servos' set-points (rad); returns them after clipping to the arm's hard position limits.

        A target of the wrong shape or with NaN/inf raises `ValueError` (the safety filter refuses those first)."""
        target = np.asarray(q, dtype=np.float64)
        if target.shape != self._shape:
            self._check_shape(target, "target")
        if not np.all(np.isfinite(target)):
            raise self._non_finite(target)
        clipped = np.minimum(np.maximum(target, self._lower), self._upper)
        with self._lock:
            if not self._connected:
                raise self._not_connected()
            self._target = clipped  # a fresh array: the physics thread reads whole references
        return clipped.copy()

    def prepare_scene(self, scene: Scene) -> Callable[[], None]:
        """Build the model of the arm on `scene` (raises `SceneModelError`, this arm unchanged, when MuJoCo refuses
        it) and return what swaps it in: between two batches of the physics thread (at once when none runs),
        carrying the state across (joint positions and velocities, the servos' set-points and the target), so
        the physics never runs on half a scene."""
        world = self._build(scene)

        def swap() -> None:
            with self._lock:
                self._pending_world = world
            if not self.realtime or self._thread is None:
                self._apply_world(self._measured.t)

        return swap

    # -- stepping -------------------------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None) -> None:
        """Put the arm at rest at `q` (default: home) with the target there too (experiments, tests).

        A real-time arm is reset between two batches of its physics thread."""
        q_new = self._rest_q(q, "q")
        with self._lock:
            t = self._measured.t
            self._target = q_new
            self._pending_reset = q_new
        if not self.realtime or self._thread is None:
            self._apply_reset(t)

    # -- internals ------------------------------------------------------------------------------------------------
    def _start_clock(self, t: float) -> None:
        self._measured = _replace_t(self._measured, t)

    def _advance_stepped(self, n: int) -> None:
        with self._lock:
            self._require_connected()
        if n > 0:
            self._integrate(n, None)

    def _advance_realtime(self, n: int, now: float) -> None:
        self._integrate(n, now)

    def _before_wake(self, now: float) -> None:
        if self._pending_world is not None:
            self._apply_world(now)
        if self._pending_reset is not None:
            self._apply_reset(now)

    def _build(self, scene: Scene) -> _World:
        """The model of the arm on `scene` and its data (any thread: it touches nothing of the running one)."""
        try:
            model = mujoco.MjModel.from_xml_string(build_gen3_mjcf(cell_from_scene(scene), timestep=self.dt))
        except ValueError as err:  # MuJoCo's compile and XML errors
            raise SceneModelError(f"the physics simulation cannot take this scene: {err}") from None
        cell = {g: model.geom(g).name.removeprefix(CELL_PREFIX)
                for g in range(model.ngeom) if model.geom(g).name.startswith(CELL_PREFIX)}
        return _World(scene, model, mujoco.MjData(model), model.site(gen3.TOOL_FRAME).id, cell)

    def _use(self, world: _World) -> None:
        #: The workcell the arm touches (its enabled objects; default: the default scene) and its model.
        self.scene, self.model, self._data, self._site, self._cell_geoms = (
            world.scene, world.model, world.data, world.site, world.cell_geoms)

    def _apply_world(self, t: float) -> None:
        """Swap in the pending model with the running one's state (physics thread, or when none runs)."""
        with self._lock:
            world, self._pending_world = self._pending_world, None
        if world is None:
            return
        old, new = self._data, world.data
        new.time = old.time
        new.qpos[:] = old.qpos
        new.qvel[:] = old.qvel
        new.ctrl[:] = old.ctrl
        new.qacc_warmstart[:] = old.qacc_warmstart
        mujoco.mj_forward(world.model, new)
        self._use(world)
        measured = self._measure(t)
        with self._lock:
            self._measured = measured

    def _apply_reset(self, t: float) -> None:
        with self._lock:
            q, self._pending_reset = self._pending_reset, None
        if q is not None:
            measured = self._place(q, t)
            with self._lock:
                self._measured = measured

    def _place(self, q: np.ndarray, t: float) -> _Measured:
        """Put the model at rest at `q` with the servos holding it (physics thread, or before it starts)."""
        d = self._data
        d.qpos[:] = q
        d.qvel[:] = 0.0
        d.ctrl[:] = q
        mujoco.mj_forward(self.model, d)
        return self._measure(t)

    def _integrate(self, n: int, t: float | None) -> None:
        """`n` physics steps toward the latest target, then publish the measured state."""
        with self._lock:
            target = self._target
        d = self._data
        d.ctrl[:] = target
        mujoco.mj_step(self.model, d, nstep=n)  # releases the GIL while it integrates
        self._steps += n
        measured = self._measure(self._steps * self.dt if t is None else t)
        with self._lock:
            self._measured = measured

    def _measure(self, t: float) -> _Measured:
        d = self._data
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._site])
        pose = np.concatenate((d.site_xpos[self._site], quat))
        return _Measured(t, d.qpos.copy(), d.qvel.copy(), d.actuator_force.copy(), pose, self._contacts())

    def _contacts(self) -> tuple[Contact, ...]:
        """The arm's contacts with the work cell (none, almost always: then this costs one comparison)."""
        d = self._data
        if d.ncon == 0:
            return ()
        out = []
        force = np.empty(6)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            cell, arm = (g1, g2) if g1 in self._cell_geoms else (g2, g1)
            if cell not in self._cell_geoms:
                continue
            mujoco.mj_contactForce(self.model, d, i, force)
            out.append(Contact(link=self.model.body(self.model.geom_bodyid[arm]).name, other=self._cell_geoms[cell],
                               position=tuple(float(v) for v in c.pos), depth=float(-c.dist),
                               force=float(abs(force[0]))))
        return tuple(out)


def _replace_t(m: _Measured, t: float) -> _Measured:
    return _Measured(t, m.q, m.dq, m.tau, m.pose, m.contacts)
