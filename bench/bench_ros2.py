"""The ROS 2 link: how long a tick's command takes to reach the robot, and how old the state is when it is used.

The stand-in robot (`embody robot ros2 --physics kinematic`: the JTC-like follower, /joint_states at ros2_kortex's
1 kHz) runs in a process of its own; this process drives `Ros2Arm` as the servo loop will, at a fixed rate on
an absolute schedule: each tick `take_events()`, `send_target(q)` (a slow sine on every joint), `read_state()`.
DDS on the loopback interface only (the shipped config), a domain and namespace of the run's own.

- tick -> receipt: from the tick's start (before `send_target`) to the stand-in taking the message off its
  reader (it waits on the reader, so it takes it as it arrives); both wall clocks are this machine's. Also the
  part of it after the write (the DDS writer's source timestamp to arrival) and the cost of `send_target`.
- lost: commands sent minus commands the stand-in received (its reader keeps 1000, so a stall of up to a
  second overwrites none).
- state age: for each new /joint_states the driver takes at a tick, the wall time it took it minus the
  message's header stamp (the stand-in stamps it as it publishes). It includes the wait for the next tick.

Several rounds per rate, in turn; each figure is the median over rounds of each round's percentile, with the
rounds' range. The driver runs at ordinary priority here; the servo loop's own figures come from its bench.

    python -m bench --only ros2 [--quick]
"""

from __future__ import annotations

import bisect
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.robots.description import get_robot
from app.robots.ros2_driver import Ros2Arm
from app.robots.ros2_link import Ros2ArmConfig
from app.ros2.participant import MAX_DOMAIN_ID, loopback_uri

RATES_HZ = (250.0, 1000.0)


def _stand_in(namespace: str, receipts: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "robot", "ros2", "--physics", "kinematic", "--ros2-namespace", namespace,
         "--receipts", str(receipts)], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("stand-in Gen3"):
        proc.kill()
        raise RuntimeError(f"the stand-in did not start: {line!r}")
    return proc


def _round(arm: Ros2Arm, rate_hz: float, seconds: float, q0: np.ndarray) -> dict:
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    ticks_ns: list[tuple[int, int, int]] = []  # (tick start, before the send, after it), wall clock
    send_us: list[float] = []
    late_us: list[float] = []
    ages_ms: list[float] = []
    seen = arm.state_times()[2]
    amplitude = np.full(q0.shape, 0.05)
    start = time.monotonic() + 0.05
    for k in range(n):
        due = start + k * period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late_us.append((time.monotonic() - due) * 1e6)
        tick_ns = time.time_ns()
        arm.take_events()
        if not arm.ready():
            raise RuntimeError(f"the link stopped being ready at tick {k}: {arm.link_status()}")
        before = time.time_ns()
        t0 = time.perf_counter()
        arm.send_target(q0 + amplitude * math.sin(2 * math.pi * 0.5 * k * period))
        send_us.append((time.perf_counter() - t0) * 1e6)
        ticks_ns.append((tick_ns, before, time.time_ns()))
        arm.read_state()
        stamp_ns, taken_ns, count = arm.state_times()
        if count != seen:
            seen = count
            ages_ms.append((taken_ns - stamp_ns) / 1e6)
    return {"ticks_ns": ticks_ns, "send_us": send_us, "late_us": late_us, "ages_ms": ages_ms}


def _p(values, q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q))


def _summary(rounds: list[list[float]], scale: float = 1.0) -> tuple[str, str]:
    """'median of round p50s' and 'median of round p99s (range)'."""
    p50s = [_p(r, 50) * scale for r in rounds]
    p99s = [_p(r, 99) * scale for r in rounds]
    return (f"{np.median(p50s):.3f}",
            f"{np.median(p99s):.3f} ({min(p99s):.3f}-{max(p99s):.3f})")


def run(quick: bool = False) -> str:
    n_rounds, seconds = (2, 1.0) if quick else (5, 3.0)
    pid = os.getpid()
    os.environ["CYCLONEDDS_URI"] = loopback_uri()  # loopback only, before any participant exists
    domain = 1 + (pid + 7) % MAX_DOMAIN_ID
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    namespace = f"/embody_bench_{pid}"
    load = os.getloadavg()[0]
    arm = Ros2Arm(get_robot("gen3"), config=Ros2ArmConfig(namespace=namespace, stale_timeout=0.5))
    with tempfile.TemporaryDirectory() as tmp:
        receipts_file = Path(tmp) / "receipts.json"
        proc = _stand_in(namespace, receipts_file)
        try:
            arm.connect()
            if not arm.wait_ready(60.0):
                raise RuntimeError("no /joint_states from the stand-in in 60 s")
            q0 = arm.read_state().q
            results: dict[float, list[dict]] = {r: [] for r in RATES_HZ}
            order = []
            for _ in range(n_rounds):
                for rate in RATES_HZ:  # the rates take turns
                    results[rate].append(_round(arm, rate, seconds, q0))
                    order.append(rate)
                    time.sleep(0.2)
            sent = arm.link_status()["commands_sent"]
            arm.disconnect()
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=60)
        stand_in = json.loads(receipts_file.read_text())
    # a command is the receipt whose writer timestamp falls inside its send_target call
    receipts = sorted(stand_in["receipts"])
    sources = [src for src, _ in receipts]
    per_rate: dict[float, dict[str, list[list[float]]]] = {r: {"tick": [], "wire": []} for r in RATES_HZ}
    matched = 0
    for rate in RATES_HZ:
        for rnd in results[rate]:
            tick_us, wire_us = [], []
            for tick, before, after in rnd["ticks_ns"]:
                i = bisect.bisect_left(sources, before)
                if i < len(sources) and sources[i] <= after:
                    src, arrived = receipts[i]
                    tick_us.append((arrived - tick) / 1e3)
                    wire_us.append((arrived - src) / 1e3)
            matched += len(tick_us)
            per_rate[rate]["tick"].append(tick_us)
            per_rate[rate]["wire"].append(wire_us)
    lost = sent - stand_in["received"]
    unmatched = stand_in["received"] - matched
    rows = []
    for rate in RATES_HZ:
        rs = results[rate]
        tick = _summary(per_rate[rate]["tick"], 1e-3)
        wire = _summary(per_rate[rate]["wire"], 1e-3)
        send = _summary([r["send_us"] for r in rs], 1e-3)
        age = _summary([r["ages_ms"] for r in rs])
        late = _summary([r["late_us"] for r in rs], 1e-3)
        count = sum(len(r["ticks_ns"]) for r in rs)
        rows.append(f"| {rate:g} Hz | {count} | {tick[0]} / {tick[1]} | {wire[0]} / {wire[1]} | "
                    f"{send[0]} / {send[1]} | {age[0]} / {age[1]} | {late[0]} / {late[1]} |")
    return "\n".join([
        "## The ROS 2 link: tick to the robot's receipt, and the state's age (loopback DDS)",
        "",
        "Command: `python -m bench --only ros2`. `Ros2Arm` driven at a fixed rate from the bench's own loop (ordinary "
        "priority; the servo loop will rerun it), against `embody robot ros2 --physics kinematic` in a process of "
        "its own (/joint_states at 1 kHz), Cyclone DDS on the loopback interface only. "
        f"{n_rounds} rounds of {seconds:g} s per rate, the rates in turn; each figure: median over rounds of the "
        "round's p50 / median of the rounds' p99 (their range). Milliseconds. The machine is shared with other "
        f"work (load average {load:.2f} at the start): the tails are partly the neighbours'.",
        "",
        "| rate | ticks | tick -> receipt | write -> receipt | send_target | state age when used | tick lateness |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"- Lost: {lost} of {sent} commands (sent by the driver, not received by the stand-in); refused by its "
        f"follower: {sum(stand_in['refused'].values())}; receipts not matched to a tick's send: {unmatched}.",
        "- tick -> receipt = the driver's work (`send_target`: the message built and serialised in Python, the "
        "write) + DDS over loopback + the stand-in's wake; write -> receipt is DDS and the wake alone.",
        "- State age: the stand-in publishes every 1 ms and the driver takes the newest at each tick, so at 250 Hz "
        "up to a tick of it is the wait for the tick.",
    ])


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
