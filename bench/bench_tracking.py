"""Tracking: how far the measured arm lags and misses its command, at 60 and 200 Hz operator rates, on the reach
experiment's motions.

A simulated participant (profile 1, app/experiment/participant.py) reaches the experiment's three targets
through the shipped model (the VAE pipeline) and the safety filter, closing the loop on the measured tool pose,
on one virtual clock: each operator tick the person sees the arm, moves, the model and the filter make a
command, and the driver integrates until the next tick (MujocoGen3: 1 ms physics steps; SimGen3: its rate
limiter at 1 kHz). Measured at every 1 ms step against the command in force:

- joint error: max over joints of |command - measured| (deg), p50 / p95 / max over the motion;
- tool error: |commanded tool position - measured tool position| (mm), p50 / p95 / max;
- lag: the delay d (ms, 1 ms resolution, 0-300 ms) that minimises the mean distance between the measured tool
  path at t and the commanded one at t - d.

Virtual time: no wall clock, so the figures are the arm's (servo gains, inertia, gravity, the filter), not this
machine's load; the physics thread's wake period (4 ms at the default 250 Hz) adds at most one period in the
live service.

    python -m bench --only tracking [--quick]
"""

from __future__ import annotations

import numpy as np

from app.console.targets import TARGETS
from app.core.paths import models_dir
from app.experiment.participant import SimulatedParticipant
from app.learning.bundle import load_bundle
from app.learning.fast_inference import FastPipeline
from app.operator.profiles import get_profile
from app.robots.description import get_robot
from app.robots.fast_kinematics import ToolPoseKernel
from app.robots.kinematics import Kinematics
from app.robots.mujoco_sim import MujocoGen3
from app.robots.safety import SafetyFilter
from app.robots.sim import SimGen3

RATES_HZ = (60.0, 200.0)
PHYSICS_DT = 0.001
MAX_LAG_S = 0.3


def _run(driver_kind: str, rate_hz: float, seconds_per_target: float, settle_s: float, seed: int = 0) -> dict:
    desc = get_robot("gen3")
    kin = Kinematics(desc)
    pose = ToolPoseKernel(kin).pose
    pipeline = FastPipeline(load_bundle(models_dir() / "default.safetensors"))
    person = SimulatedParticipant(get_profile(1), kin, np.random.default_rng(seed))
    q0 = np.asarray(pipeline(person.start_angles), dtype=float)
    if driver_kind == "mujoco":
        driver = MujocoGen3(desc, realtime=False, initial_q=q0)
    else:
        driver = SimGen3(desc, control_rate_hz=1.0 / PHYSICS_DT, realtime=False, initial_q=q0)
    safety = SafetyFilter(desc)
    driver.connect()
    safety.arm(driver.read_state().q, 0.0)
    dt = 1.0 / rate_hz
    t, steps = 0.0, 0
    cmd_q, cmd_xyz, meas_q, meas_xyz, recording = [], [], [], [], []
    plan = [(None, settle_s)] + [(target, seconds_per_target) for target in TARGETS]
    for target, duration in plan:
        person.new_target()
        end = t + duration
        while t < end:
            state = driver.read_state()
            person.observe(t, np.array(state.tool.xyz), np.array(state.tool.quat_wxyz))
            angles = person.start_angles if target is None else person.step(t, dt, target)
            q = safety.filter(np.asarray(pipeline(angles), dtype=float), t).q
            sent = driver.send_target(q)
            xyz = pose(sent)[:3].copy()
            t += dt
            n = int(round(t / PHYSICS_DT)) - steps
            for _ in range(n):
                state = driver.step(1)
                steps += 1
                if target is not None:  # the settle is not scored
                    cmd_q.append(sent)
                    cmd_xyz.append(xyz)
                    meas_q.append(state.q)
                    meas_xyz.append(np.array(state.tool.xyz))
            recording.append(target is not None)
    driver.disconnect()
    cq, mq, cx, mx = (np.array(a) for a in (cmd_q, meas_q, cmd_xyz, meas_xyz))
    joint_deg = np.rad2deg(np.max(np.abs(cq - mq), axis=1))
    tool_mm = 1000.0 * np.linalg.norm(cx - mx, axis=1)
    lags = np.arange(0, int(MAX_LAG_S / PHYSICS_DT) + 1)
    cost = [float(np.mean(np.linalg.norm(mx[k:] - cx[: len(cx) - k], axis=1))) for k in lags]
    best = int(lags[int(np.argmin(cost))])
    return {
        "joint_deg": np.percentile(joint_deg, [50, 95, 100]),
        "tool_mm": np.percentile(tool_mm, [50, 95, 100]),
        "lag_ms": best * PHYSICS_DT * 1000.0,
        "residual_mm": 1000.0 * cost[best],
        "seconds": len(cq) * PHYSICS_DT,
    }


def run(quick: bool = False) -> str:
    import os

    seconds = 6.0 if quick else 12.0
    load = os.getloadavg()[0]
    rows = []
    for rate in RATES_HZ:
        for kind in ("sim", "mujoco"):
            r = _run(kind, rate, seconds, settle_s=2.0)
            j, p = r["joint_deg"], r["tool_mm"]
            rows.append(f"| {rate:.0f} Hz | {'MujocoGen3 (physics)' if kind == 'mujoco' else 'SimGen3 (kinematic)'} "
                        f"| {r['lag_ms']:.0f} | {r['residual_mm']:.1f} | {j[0]:.2f} / {j[1]:.2f} / {j[2]:.2f} "
                        f"| {p[0]:.1f} / {p[1]:.1f} / {p[2]:.1f} | {r['seconds']:.0f} |")
    return "\n".join([
        "## Tracking: command to measured arm",
        "",
        f"`python -m bench --only tracking{' --quick' if quick else ''}` (load average {load:.1f} at the start; "
        "virtual time, so the figures do not depend on it). Profile 1 reaches the three targets through the shipped "
        f"model and the safety filter, {seconds:.0f} s per target, closing the loop on the measured tool; every "
        "1 ms step is scored against the command in force (bench/bench_tracking.py).",
        "",
        "| operator rate | driver | lag (ms) | tool error after the lag (mm) | joint error p50 / p95 / max (deg) "
        "| tool error p50 / p95 / max (mm) | scored (s) |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        "SimGen3 follows a ramp at the velocity limit v a braking distance v^2 / (2 a) behind (4.4 deg at 0.8727 rad/s and 5 rad/s^2), and the simulated person drives the command at the limit much of the time, so the kinematic arm lags too; the physics arm's servos (kv / kp = 50 ms on joints 1-4, 100 ms on 5-7) lag by time instead, and sag by tau / kp under gravity.",
    ])


if __name__ == "__main__":
    print(run(quick=True))
