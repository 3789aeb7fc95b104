"""The servo loop's process: `python -m app.servo.process --fd N` (the web process starts it: app/teleop/servo_link.py).

N is this process's end of the socket pair (app/servo/channel.py). The first message is `Start` (the settings,
the workcell, the model, where a simulated arm starts); then the process

1. builds the driver, the safety filter, the collision guard and the loop (app/servo/loop.py), connects the
   driver and loads every compiled kernel (the first call of each), all at ordinary priority;
2. asks for real-time priority (`SCHED_FIFO`, else nice; `--no-realtime` skips it) for its threads, the
   driver's own included, except the worker thread that builds a physics arm's new workcell, as ros2_control's
   controller_manager does; refused, it says so once (the log, `Ready`, health) and runs at ordinary priority;
3. with `--ros2-publish`, joins ROS 2 to publish the arm (`_publisher`);
4. answers `Ready`, then ticks at the fixed rate until `Stop`: every tick it drains the channel (frames and
   commands), runs the tick and sends its result. It sleeps between ticks and never spins.

When the web process goes away (its end of the pair closes) no frame comes any more, so the loop's watchdog
holds the arm; once the hold has lasted `ORPHAN_HOLD_S` the process disconnects the driver and ends.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import socket
import sys
import threading
import time
from collections.abc import Callable
from queue import SimpleQueue
from typing import TYPE_CHECKING, Any

import numpy as np

from app.core import realtime
from app.robots.factory import make_driver
from app.servo import channel
from app.servo.channel import Channel, unpickle
from app.servo.loop import ServoLoop
from app.servo.messages import Direct, EStop, Ready, Start, Stop, unpack_frame
from app.servo.ticker import Ticker

if TYPE_CHECKING:
    from app.ros2.arm_topics import ArmPublisher

log = logging.getLogger("embody.servo")

START_TIMEOUT_S = 60.0
#: s the arm is held after the web process went away, before the driver is disconnected and the process ends
ORPHAN_HOLD_S = 1.0


class Worker:
    """One thread at ordinary priority for the loop's slow work (`ServoLoop.offload`)."""

    def __init__(self) -> None:
        self._jobs: SimpleQueue[tuple[Callable[[], Any], Callable[[Any, BaseException | None], None]] | None] = \
            SimpleQueue()
        self.thread = threading.Thread(target=self._run, name="servo-worker", daemon=True)
        self.thread.start()

    def submit(self, work: Callable[[], Any], done: Callable[[Any, BaseException | None], None]) -> None:
        self._jobs.put((work, done))

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            work, done = job
            try:
                result = work()
            except Exception as exc:  # noqa: BLE001 - handed to `done`
                done(None, exc)
            else:
                done(result, None)

    def stop(self) -> None:
        self._jobs.put(None)


def _wait_start(ch: Channel) -> Start:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        select.select([ch], [], [], 1.0)
        for kind, payload in ch.receive():
            message = unpickle(payload) if kind == channel.PICKLED else None
            if isinstance(message, Start):
                return message
        if ch.closed:
            raise SystemExit("servo: the web process went away before it started the loop")
    raise SystemExit("servo: no Start message from the web process")


def build(start: Start, offload: Any = None) -> ServoLoop:
    """The driver (not yet connected) and the loop around it, as `Start` says."""
    settings = start.settings
    kw: dict[str, Any] = {"control_rate_hz": settings.control_rate_hz, "settings": settings}
    if start.initial_q is not None:
        kw["initial_q"] = np.array(start.initial_q)
    driver = make_driver(settings.driver, robot=settings.robot, scene=start.scene, **kw)
    if settings.servo_rate:  # the driver's own rate unless the operator set one (a link's time_from_start follows)
        driver.servo_rate_hz = settings.servo_rate
    rate = driver.servo_rate_hz
    return ServoLoop(settings, driver, start.scene, rate, model=start.model, estopped=start.estopped,
                     estop_reason=start.estop_reason, offload=offload)


def _warm(loop: ServoLoop) -> None:
    """The first call of each compiled kernel the tick makes, before the loop is raised (loading a kernel's
    machine code from numba's cache happens on that call)."""
    q = np.array(loop.description.home, dtype=float)
    if loop.driver.ready():  # (a link driver may have no state yet)
        q = loop.driver.read_state().q
    loop.tool.pose(q)
    if loop.model is not None:
        loop.model.pipeline(np.zeros(12))
        loop.model.pipeline.out_of_range(np.zeros(12))
    if loop.collision is not None:
        loop.collision.distances(q)


def _publisher(loop: ServoLoop) -> ArmPublisher | None:
    """`--ros2-publish`: the arm's joint_states every tick and its URDF latched (app/ros2/arm_topics.py), made
    after the priority is raised, so that under SCHED_FIFO Cyclone's own threads start at ordinary priority
    (SCHED_RESET_ON_FORK) and never preempt a tick. One that cannot join the graph is logged and the loop runs
    without it."""
    if not loop.settings.ros2_publish:
        return None
    from app.ros2.arm_topics import ArmPublisher, ros_urdf  # DDS loads only when asked for

    settings, d = loop.settings, loop.description
    try:  # the URDF the console draws (meshes or primitives), its meshes' paths as URIs a ROS 2 viewer resolves
        publisher = ArmPublisher.from_settings(settings, d.joint_names, ros_urdf(d.visual_urdf(settings.robot_visual)))
    except Exception as exc:  # noqa: BLE001 - publishing is for onlookers: the arm runs without it
        log.error("servo loop: --ros2-publish could not join ROS 2 (%s); the arm is not published", exc)
        return None
    loop.state_sink = lambda s: publisher.publish(s.t, s.q, s.dq, s.tau)
    log.info("servo loop: publishing %s on ROS 2 domain %d", " and ".join(publisher.topics), publisher.domain_id)
    return publisher


def run(ch: Channel, start: Start) -> None:
    worker = Worker()
    loop = build(start, offload=worker.submit)
    loop.driver.connect()
    _warm(loop)
    priority = realtime.raise_process(exclude={worker.thread.native_id}) if start.settings.realtime \
        else realtime.Priority("normal", 0, "--no-realtime")
    if start.settings.realtime and priority.policy != "fifo":
        log.warning("servo loop: real-time priority refused (%s); it runs at %s priority", priority.detail,
                    priority.policy)
    publisher = _publisher(loop)
    ticker = Ticker(loop.rate_hz)
    loop.lateness, loop.overruns = ticker.lateness_us, lambda: ticker.overruns
    ch.send(Ready(os.getpid(), loop.rate_hz, priority.public(), type(loop.driver).__name__, loop.status()))
    ch.flush()
    log.debug("servo loop at %.0f Hz on %s (%s)", loop.rate_hz, type(loop.driver).__name__, priority.policy)
    stop = False
    orphaned_at: float | None = None
    ticker.start()
    try:
        while not stop:
            n, due, now, late = ticker.wait()
            for kind, payload in ch.receive():
                if kind == channel.FRAME:
                    loop.frame(*unpack_frame(payload))
                    continue
                message = unpickle(payload)
                if isinstance(message, Stop):
                    stop = True
                elif isinstance(message, EStop | Direct) or hasattr(message, "id"):
                    loop.command(message)
                else:
                    log.warning("servo: unknown message %r", type(message).__name__)
            loop.tick(n, due, now, late)
            for kind, payload in loop.outbox:
                if kind == channel.TARGET:
                    ch.send_raw(kind, payload)
                else:
                    ch.send(payload)
            loop.outbox.clear()
            ch.flush()
            if ch.closed:  # the web process is gone: the watchdog holds; then the process ends
                orphaned_at = orphaned_at or time.monotonic()
                if time.monotonic() - orphaned_at > loop.settings.watchdog_timeout + ORPHAN_HOLD_S:
                    held = loop.driver.read_state()
                    print(f"servo: the web process went away; the arm held at {np.round(held.q, 4).tolist()}, "
                          f"max |dq| {float(np.max(np.abs(held.dq))):.4f} rad/s", file=sys.stderr, flush=True)
                    break
            ticker.advance()
    finally:
        worker.stop()
        loop.driver.disconnect()
        if publisher is not None:
            publisher.close()


def main() -> None:
    parser = argparse.ArgumentParser(description="embody's servo loop (started by `embody serve`)")
    parser.add_argument("--fd", type=int, required=True, help="this end of the web process's socket pair")
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args()
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    ch = Channel(socket.socket(fileno=args.fd))
    run(ch, _wait_start(ch))


if __name__ == "__main__":
    main()
