"""Per-command cost of the collision guard (Gen3, default workcell), warm and after 5 ms idle, beside coal.

The commands are what the safety filter sends for the 86 demonstration actions at 250 Hz and for a smooth
random stream across the training ranges (the joint law first, without the guard; the stream is replayed).
For each command: `CollisionGuard.check` (distances of the 7 self pairs and every arm capsule against the
table and the operator's box, each capsule refined by its hull within 5 cm, the swept check from the previous
command, MoveIt Servo's scale, the condition number: one compiled call) timed alone; then the whole `SafetyFilter.filter` with and without the
guard, alternating command by command so load hits both alike. Warm: back to back; cold: each call after a
5 ms sleep (the idle between frames at 200 Hz). For scale, Pinocchio + coal's `computeDistances` on the same
capsules plus the two boxes (one configuration, no swept check). Last, a servo loop's whole tick with a new
frame (`ServoLoop.tick`: networks, filter, guard, driver, tool pose, the target message) with collision checking
on and off, two loops side by side with the shipped bundle, tick by tick alternating, each after 5 ms idle.
`python -m bench --only collision`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

COLD_GAP_S = 0.005
TARGET_P99_US = 30.0


def _commands(limit: int) -> list[np.ndarray]:
    """Targets from the demonstrations and a smooth random stream (rad), in order."""
    from app.operator.actions import ACTIONS, action_trajectory
    from app.robots.description import get_robot

    desc = get_robot("gen3")
    out: list[np.ndarray] = []
    for action in ACTIONS:
        out.extend(np.ascontiguousarray(q) for q in action_trajectory(action, 250.0)[1])
    lo, hi = desc.training_bounds()
    rng = np.random.default_rng(5)
    phase, freq = rng.uniform(0, 2 * np.pi, 7), rng.uniform(0.1, 0.6, 7)
    for i in range(limit):
        out.append(lo + (hi - lo) * (0.5 + 0.5 * np.sin(freq * i / 250.0 + phase)))
    step = max(1, len(out) // limit)
    return out[::step][:limit]


def _stats(us: list[float]) -> str:
    a = np.asarray(us)
    return f"{np.median(a):.1f} / {np.percentile(a, 99):.1f}"


def _p99(us: list[float]) -> float:
    return float(np.percentile(np.asarray(us), 99))


def _service_frames(n: int) -> dict[bool, list[float]]:
    """Per tick (us) of a servo loop with and without collision checking (`ServoLoop.tick` with a new frame:
    networks, filter, guard, driver, tool pose, the target message), two loops side by side on stepped arms with
    the shipped bundle, tick by tick alternating, each after 5 ms idle."""
    from app.core.config import Settings
    from app.learning.bundle import load_bundle
    from app.learning.fast_inference import FastPipeline
    from app.robots.sim import SimGen3
    from app.robots.workcell import default_scene
    from app.servo.loop import ServoLoop
    from app.servo.messages import Model
    from bench.bench_latency import _angles

    model = Model("shipped", FastPipeline(load_bundle(ROOT / "models" / "default.safetensors")).folded())
    loops = {}
    for on in (True, False):
        driver = SimGen3(realtime=False)
        driver.connect()
        loops[on] = ServoLoop(Settings(viser=False, collision=on), driver, default_scene(), 250.0, model=model)
    out: dict[bool, list[float]] = {True: [], False: []}
    for i in range(n):
        angles = np.array(_angles(i, 200.0))
        for on, loop in loops.items():
            time.sleep(COLD_GAP_S)
            t0 = time.perf_counter_ns()
            loop.frame(i, t0, None, angles)
            loop.tick(i, t0, t0)
            out[on].append((time.perf_counter_ns() - t0) / 1000)
            loop.outbox.clear()
            loop.driver.step(1)
    return out


def run(quick: bool = False) -> str:
    import pinocchio as pin

    from app.robots.collision_guard import make_guard
    from app.robots.description import get_robot
    from app.robots.kinematics import Kinematics
    from app.robots.safety import SafetyFilter
    from app.robots.workcell import default_scene

    n_warm, n_cold = (4000, 300) if quick else (20000, 2000)
    desc = get_robot("gen3")
    targets = _commands(n_warm)
    # what the joint law sends for them (the guard sees these)
    plain = SafetyFilter(desc)
    plain.arm(targets[0], 0.0)
    sent = [plain.filter(q, (i + 1) * 0.004).q for i, q in enumerate(targets)]
    load_start = os.getloadavg()

    guard = make_guard(desc)
    guard.reset(sent[0])
    warm_check: list[float] = []
    for q in sent:
        x = q.copy()
        t0 = time.perf_counter_ns()
        guard.check(x)
        warm_check.append((time.perf_counter_ns() - t0) / 1000)
    warm_check = warm_check[100:]

    cold_check: list[float] = []
    guard.reset(sent[0])
    stride = max(1, len(sent) // n_cold)
    previous = sent[0]
    for q in sent[::stride][:n_cold]:
        guard.reset(previous)  # the step from the previous command sampled, as a stream would have it
        x = q.copy()
        time.sleep(COLD_GAP_S)
        t0 = time.perf_counter_ns()
        guard.check(x)
        cold_check.append((time.perf_counter_ns() - t0) / 1000)
        previous = q

    # the whole filter with and without the guard, alternating
    with_guard, without = SafetyFilter(desc, collision=make_guard(desc)), SafetyFilter(desc)
    with_guard.arm(targets[0], 0.0)
    without.arm(targets[0], 0.0)
    f_warm: dict[str, list[float]] = {"with": [], "without": []}
    for i, q in enumerate(targets):
        for key, f in (("with", with_guard), ("without", without)):
            t0 = time.perf_counter_ns()
            f.filter(q, (i + 1) * 0.004)
            f_warm[key].append((time.perf_counter_ns() - t0) / 1000)
    f_cold: dict[str, list[float]] = {"with": [], "without": []}
    base_t = (len(targets) + 1) * 0.004
    for i, q in enumerate(targets[::stride][:n_cold]):
        for key, f in (("with", with_guard), ("without", without)):
            time.sleep(COLD_GAP_S)
            t0 = time.perf_counter_ns()
            f.filter(q, base_t + (i + 1) * 0.004)
            f_cold[key].append((time.perf_counter_ns() - t0) / 1000)

    # coal on the same capsules and boxes, one configuration per call
    import coal

    kin = Kinematics(desc)
    model = desc.collision
    geom = model.geometry_model(kin.model)
    boxes = []
    for o in default_scene().enabled():
        obj = pin.GeometryObject(o.name, 0, pin.SE3(o.pose.rotation(), np.array(o.pose.xyz)), coal.Box(*o.size))
        boxes.append(geom.addGeometryObject(obj))
    for c in model.scene_capsules:
        for b in boxes:
            geom.addCollisionPair(pin.CollisionPair(c, b))
    gdata = pin.GeometryData(geom)
    data = kin.model.createData()
    coal_us: list[float] = []
    for q in sent[: max(500, n_warm // 10)]:
        t0 = time.perf_counter_ns()
        pin.computeDistances(kin.model, data, geom, gdata, q)
        coal_us.append((time.perf_counter_ns() - t0) / 1000)
    service_us = _service_frames(n_cold)
    load_end = os.getloadavg()

    p99 = _p99(warm_check)
    verdict = "meets" if p99 <= TARGET_P99_US else "misses"
    entries = len(guard.entries)
    return "\n".join([
        "## Collision guard (per command, Gen3, default workcell)",
        "",
        f"`python -m bench --only collision{' --quick' if quick else ''}`: {len(sent)} commands (the 86 "
        f"demonstrations at 250 Hz and a smooth random stream), {entries} distances per configuration "
        f"({len(model.pairs)} capsule pairs for the 7 self pairs, {len(model.scene_capsules)} capsules x 2 boxes, "
        f"each refined by its hull within 5 cm: {sum(len(h) for h in model.hulls)} hull vertices in all). "
        f"Load average {load_start[0]:.2f} at the start, {load_end[0]:.2f} at the end (1 min; "
        f"{load_start[1]:.2f} / {load_end[1]:.2f} over 5 min). Microseconds, median / p99.",
        "",
        "| what | warm | after 5 ms idle |",
        "|---|---|---|",
        f"| `CollisionGuard.check` (distances, swept check, scale, condition number) | {_stats(warm_check)} | "
        f"{_stats(cold_check)} |",
        f"| `SafetyFilter.filter` with the guard | {_stats(f_warm['with'])} | {_stats(f_cold['with'])} |",
        f"| `SafetyFilter.filter` without it | {_stats(f_warm['without'])} | {_stats(f_cold['without'])} |",
        f"| Pinocchio + coal `computeDistances`, same capsules and boxes (one configuration) | "
        f"{_stats(coal_us)} | - |",
        f"| `ServoLoop.tick` with a new frame, collision checking on | - | "
        f"{_stats(service_us[True])} |",
        f"| `ServoLoop.tick` with a new frame, collision checking off (`EMBODY_COLLISION=false`) | - | "
        f"{_stats(service_us[False])} |",
        "",
        f"Target <= {TARGET_P99_US:.0f} us p99 warm for the guard's per-command work: {verdict} it "
        f"({p99:.1f} us).",
    ])
