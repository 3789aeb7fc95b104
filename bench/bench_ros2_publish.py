"""`embody serve --ros2-publish`: what publishing the arm costs the servo loop's tick.

This process runs what the servo loop's process runs: a `ServoLoop` on a real-time SimGen3 with the shipped
model, ticked on `Ticker`'s absolute schedule, an operator frame every 10 ms (100 Hz, the IMU suit's rate), the
priority raised as `app.servo.process` raises it and the publishers made after that. Each round the tick's state
sink is one of:

- off: no sink (the tick as it is without `--ros2-publish`);
- no subscriber: an `ArmPublisher` in a namespace nobody reads;
- 1 subscriber: an `ArmPublisher` whose /joint_states a reader in a process of its own takes (a viewer);
- objects, no subscriber: for comparison, a JointState object written through `Writer.write` (cyclonedds'
  own write path, the message serialised by `JointState.serialize`), to a namespace nobody reads.

Per tick: the sink's call (`ArmPublisher.publish`: the stamp, the packed bytes, the DDS write; the state itself
is the one the tick already read) and the whole `ServoLoop.tick`. DDS on the loopback interface only, a domain
and namespace of the run's own. Several rounds per rate, the sinks in turn; each figure is the median over rounds
of each round's percentile, with the rounds' range.

    python -m bench --only ros2_publish [--quick]
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np

from app.core import realtime
from app.core.config import Settings
from app.learning.bundle import load_bundle
from app.learning.fast_inference import FastPipeline
from app.robots.description import get_robot
from app.robots.sim import SimGen3
from app.robots.workcell import default_scene
from app.ros2.arm_topics import ArmPublisher, ros_urdf
from app.ros2.messages import Header, JointState, Time
from app.ros2.participant import MAX_DOMAIN_ID, Participant, domain_id, loopback_uri
from app.ros2.qos import SYSTEM_DEFAULT
from app.servo.loop import ServoLoop
from app.servo.messages import Model
from app.servo.ticker import Ticker

RATES_HZ = (250.0, 1000.0)
SINKS = ("off", "no subscriber", "1 subscriber", "objects, no subscriber")
FRAME_HZ = 100.0
NEUTRAL = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0])

#: The viewer: takes every /joint_states in `argv[1]`'s namespace until stdin closes, then prints the count.
SUBSCRIBER = """
import sys, threading
from app.ros2.messages import JointState
from app.ros2.participant import Participant, domain_id
from app.ros2.qos import QosProfile
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
n = 0
with Participant(domain_id(), namespace=sys.argv[1]) as p:
    r = p.reader("joint_states", JointState, QosProfile("reliable", 1000))  # none overwritten before it is taken
    print("ready", flush=True)
    while not done.is_set():
        if r.wait(0.1):
            n += len(r.take(256))
print(n, flush=True)
"""


class ObjectPublisher:
    """/joint_states as JointState objects through `Writer.write` (the path `ArmPublisher` does not take)."""

    def __init__(self, participant: Participant, joint_names: tuple[str, ...]) -> None:
        self._w = participant.writer("joint_states", JointState, SYSTEM_DEFAULT)
        self._names = list(joint_names)
        self._offset = time.time_ns() - time.monotonic_ns()

    def publish(self, t, q, dq, tau=None) -> None:  # noqa: ANN001 - ArmPublisher.publish's
        self._w.write(JointState(header=Header(stamp=Time.from_ns(self._offset + round(t * 1e9))), name=self._names,
                                 position=q.tolist(), velocity=dq.tolist(), effort=[] if tau is None else tau.tolist()))


def _round(loop: ServoLoop, rate_hz: float, seconds: float, publisher: ArmPublisher | ObjectPublisher | None) -> dict:
    publish_ns: list[int] = []
    tick_ns: list[int] = []
    if publisher is None:
        loop.state_sink = None
    else:
        def sink(s) -> None:  # noqa: ANN001 - a RobotState
            t0 = time.perf_counter_ns()
            publisher.publish(s.t, s.q, s.dq, s.tau)
            publish_ns.append(time.perf_counter_ns() - t0)

        loop.state_sink = sink
    ticker = Ticker(rate_hz)
    frame_every = max(1, round(rate_hz / FRAME_HZ))
    ticker.start()
    for k in range(int(seconds * rate_hz)):
        n, due, now, late = ticker.wait()
        if k % frame_every == 0:
            angles = NEUTRAL.copy()
            angles[3] += 20.0 * np.sin(2 * np.pi * 0.25 * k / rate_hz)
            loop.frame(k, time.perf_counter_ns(), None, angles)
        t0 = time.perf_counter_ns()
        loop.tick(n, due, now, late)
        tick_ns.append(time.perf_counter_ns() - t0)
        loop.outbox.clear()
        ticker.advance()
    if loop.state_sink is None and publisher is not None:
        raise RuntimeError("the publisher failed during the round (see the log)")
    return {"publish": publish_ns, "tick": tick_ns, "overruns": ticker.overruns}


def _summary(rounds: list[list[int]]) -> str:
    """'median of round p50s / median of round p99s (range)', microseconds."""
    if not rounds or not rounds[0]:
        return "-"
    p50s = [np.percentile(r, 50) / 1e3 for r in rounds]
    p99s = [np.percentile(r, 99) / 1e3 for r in rounds]
    return f"{np.median(p50s):.1f} / {np.median(p99s):.1f} ({min(p99s):.1f}-{max(p99s):.1f})"


def run(quick: bool = False) -> str:
    n_rounds, seconds = (2, 1.0) if quick else (5, 3.0)
    pid = os.getpid()
    os.environ["CYCLONEDDS_URI"] = loopback_uri()  # loopback only, before any participant exists
    os.environ["ROS_DOMAIN_ID"] = str(1 + (pid + 11) % MAX_DOMAIN_ID)
    read_ns, unread_ns = f"/embody_bench_{pid}", f"/embody_bench_{pid}_unread"
    load = os.getloadavg()[0]
    gen3 = get_robot("gen3")
    model = Model("shipped", FastPipeline(load_bundle(Settings().model_path())).folded())
    viewer = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, read_ns], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        if viewer.stdout.readline().strip() != "ready":
            raise RuntimeError("the subscriber did not start")
        results: dict[float, dict[str, list[dict]]] = {r: {s: [] for s in SINKS} for r in RATES_HZ}
        priority = None
        published = 0
        for rate in RATES_HZ:
            driver = SimGen3(gen3, control_rate_hz=rate)
            loop = ServoLoop(Settings(viser=False), driver, default_scene(), rate, model=model)
            driver.connect()
            try:
                loop.tool.pose(driver.read_state().q)
                loop.model.pipeline(np.zeros(12))
                priority = realtime.raise_process()
                urdf = ros_urdf(gen3.urdf_path)
                with ArmPublisher(gen3.joint_names, urdf, namespace=read_ns) as watched, \
                        ArmPublisher(gen3.joint_names, urdf, namespace=unread_ns) as unwatched, \
                        Participant(domain_id(), namespace=unread_ns + "_objects") as plain:
                    objects = ObjectPublisher(plain, gen3.joint_names)
                    end = time.monotonic() + 30
                    while watched.subscribers() < 1 and time.monotonic() < end:
                        time.sleep(0.01)
                    if watched.subscribers() < 1 or unwatched.subscribers() != 0:
                        raise RuntimeError("the subscriber did not match (or matched the unread namespace)")
                    for _ in range(n_rounds):
                        for sink, publisher in zip(SINKS, (None, unwatched, watched, objects), strict=True):
                            results[rate][sink].append(_round(loop, rate, seconds, publisher))
                            time.sleep(0.2)
                    published += watched.published
            finally:
                driver.disconnect()
    finally:
        viewer.stdin.close()
        try:
            received = int(viewer.stdout.readline() or -1)
            viewer.wait(timeout=30)
        except (ValueError, subprocess.TimeoutExpired):
            viewer.send_signal(signal.SIGKILL)
            received = -1
    rows = []
    for rate in RATES_HZ:
        off = np.median([np.percentile(r["tick"], 50) for r in results[rate]["off"]]) / 1e3
        for sink in SINKS:
            rs = results[rate][sink]
            ticks = sum(len(r["tick"]) for r in rs)
            overruns = sum(r["overruns"] for r in rs)
            added = np.median([np.percentile(r["tick"], 50) for r in rs]) / 1e3 - off
            rows.append(f"| {rate:g} Hz | {sink} | {ticks} | {_summary([r['publish'] for r in rs])} | "
                        f"{_summary([r['tick'] for r in rs])} | {'-' if sink == 'off' else f'{added:+.1f}'} | "
                        f"{overruns} |")
    return "\n".join([
        "## Publishing the arm on ROS 2 (`serve --ros2-publish`): the cost per servo tick",
        "",
        "Command: `python -m bench --only ros2_publish`. A `ServoLoop` on a real-time SimGen3 with the shipped "
        "model, ticked on the servo loop's own schedule (`Ticker`), a frame every 10 ms; priority as the servo "
        f"process asks for it (got: {priority.policy if priority else '?'}), the publishers made after the raise. "
        "Per tick, the sink: off (no `--ros2-publish`), an `ArmPublisher` nobody reads, or one whose /joint_states "
        "a subscriber in another process takes. Cyclone DDS on the loopback interface only. "
        f"{n_rounds} rounds of {seconds:g} s per sink and rate, the sinks in turn; each figure: median over rounds "
        "of the round's p50 / median of the rounds' p99 (their range). Microseconds. The machine is shared with "
        f"other work (load average {load:.2f} at the start): the tails are partly the neighbours'.",
        "",
        "| rate | sink | ticks | publish (the sink's call) | whole tick | tick p50 minus off's | overruns |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"- The subscriber received {received} of the {published} messages published to it.",
        "- publish = the stamp + `PackedJointStates.pack` (two `struct.pack_into`) + the DDS write. On a tick "
        "with a target message the state is the one the tick already read; on the others (3 of 4 at 250 Hz, 9 of "
        "10 at 1 kHz) the loop reads it for the sink (`read_state`), which the whole tick includes: the tick's "
        "p50 minus the same rate's without a sink is what publishing adds to a tick.",
    ])


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
