"""The service's per-frame hot path, stage by stage, warm and after idling, beside the implementations it replaced.

In one process (no sockets): a `TeleopService` with the shipped default bundle and the simulated Gen3. A frame's
five stages (parse, network, safety filter, driver, tool pose) run in the service's order, each timed: frames
back to back (warm), then each frame after a 5 ms sleep (cold: the idle between frames at 200 Hz, after which
every call runs from caches that other work evicted). The same stages with the previous implementations where
they are still at hand (json.loads + the pydantic contract, the precomputed-numpy network of
bench/bench_inference.py, Pinocchio + pin.Quaternion) alternate with them frame by frame, so load hits both
alike. Then the service's own entry point (parse + `handle_values`) cold, and the same after a gap spent
sleeping vs spinning (what `--busy-poll` changes). `python -m bench --only hot_path`.
"""

from __future__ import annotations

import asyncio
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin

from bench.bench_inference import NumpyFolded
from bench.bench_latency import _angles

ROOT = Path(__file__).resolve().parents[1]
COLD_GAP_S = 0.005


def _paths(svc, texts: list[str]) -> dict[str, list[tuple[str, Callable[[int], object]]]]:
    """The frame's stages in order, as the service runs them, and the same with the previous implementations
    where they are still at hand (the safety filter and the driver are the same in both)."""
    from app.wire.messages import OperatorFrame, parse_frame_fast

    pipeline = svc.active.pipeline
    numpy_path = NumpyFolded(pipeline)
    kin, tool = svc.kin, svc.tool
    state: dict[str, object] = {}
    clock = [time.perf_counter()]

    def parse_fast(i: int) -> None:
        seq, t, angles = parse_frame_fast(texts[i])
        state["a"] = np.array(angles, dtype=np.float64)

    def parse_pydantic(i: int) -> None:
        frame = OperatorFrame.model_validate(json.loads(texts[i]))
        state["a"] = np.array(frame.angles, dtype=np.float64)

    def safety(i: int) -> None:
        clock[0] += 0.005
        state["q"] = svc.safety.filter(state["q_raw"], clock[0]).q

    def send(i: int) -> None:
        state["sent"] = svc.driver.send_target(state["q"])

    def pinocchio_pose(i: int) -> None:
        pose = kin.tool_pose(state["sent"])
        q = pin.Quaternion(pose.rotation)
        state["tool"] = [*pose.translation.tolist(), q.w, q.x, q.y, q.z]

    return {
        "current": [("parse", parse_fast), ("network", lambda i: state.__setitem__("q_raw", pipeline(state["a"]))),
                    ("safety filter", safety), ("driver send_target", send),
                    ("tool pose", lambda i: state.__setitem__("tool", tool.pose(state["sent"]).tolist()))],
        "previous": [("parse", parse_pydantic),
                     ("network", lambda i: state.__setitem__("q_raw", numpy_path(state["a"]))),
                     ("safety filter", safety), ("driver send_target", send), ("tool pose", pinocchio_pose)],
    }


GAP_BLOCK = 100
GAP_BLOCKS = 4
#: s before the frame that the prewarm's rehearsal runs in the last gap mode (app/teleop/prewarm.py)
REHEARSAL_LEAD_S = 0.0015
REHEARSED = "sleeping, the hot path rehearsed 1.5 ms before the frame (the prewarm)"
#: How each gap between frames is spent: (name, seconds of it spun at its end; the rest slept).
GAP_MODES: tuple[tuple[str, float], ...] = (("sleeping", 0.0), ("sleeping 3 ms, then spinning 2 ms", 0.002),
                                            ("spinning", COLD_GAP_S), (REHEARSED, 0.0))


def _sleep_or_spin(svc, texts: list[str], n: int) -> dict[tuple[str, str], list[float]]:
    """The entry point after a gap slept vs spun, in alternating blocks; and the network right after each frame."""
    from app.wire.messages import parse_frame_fast

    out: dict[tuple[str, str], list[float]] = {(m, k): [] for m, _ in GAP_MODES for k in ("frame", "network")}
    seq = 10**6
    block = min(GAP_BLOCK, n)
    for _ in range(GAP_BLOCKS):
        for mode, spun in GAP_MODES:
            for i in range(block):
                if mode == REHEARSED:
                    time.sleep(COLD_GAP_S - REHEARSAL_LEAD_S)
                    svc.rehearse()
                    time.sleep(REHEARSAL_LEAD_S)
                elif spun < COLD_GAP_S:
                    time.sleep(COLD_GAP_S - spun)
                end = time.perf_counter() + spun
                while time.perf_counter() < end:
                    os.sched_yield()  # as the busy poller does: the GIL and the CPU go to whoever waits
                t0 = time.perf_counter_ns()
                _, t, angles = parse_frame_fast(texts[i])
                svc.handle_values(seq, t, angles, t0)
                t1 = time.perf_counter_ns()
                svc.active.pipeline(np.array(angles))
                t2 = time.perf_counter_ns()
                out[mode, "frame"].append((t1 - t0) / 1000.0)
                out[mode, "network"].append((t2 - t1) / 1000.0)
                seq += 1
    return out


def run(quick: bool = False) -> str:
    from app.core.config import Settings
    from app.teleop.service import TeleopService

    n_warm, n_cold = (300, 100) if quick else (2000, 600)
    texts = [json.dumps({"type": "frame", "seq": i, "t": 1.0 + i / 200, "angles": _angles(i, 200.0)})
             for i in range(max(n_warm, n_cold))]
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="embody-bench-") as tmp:
        settings = Settings(models_dir=ROOT / "models", recordings_dir=Path(tmp), viser=False)

        async def measure() -> tuple[dict, dict, list[str]]:
            svc = TeleopService(settings)
            await svc.start()
            try:
                paths = _paths(svc, texts)
                times = {(p, name, mode): [] for p, stages in paths.items() for name, _ in stages
                         for mode in ("warm", "cold")}
                whole = {(p, mode): [] for p in paths for mode in ("warm", "cold")}
                for mode, n in (("warm", n_warm), ("cold", n_cold)):
                    for i in range(n):
                        for p, stages in paths.items():  # the two paths alternate frame by frame
                            if mode == "cold":
                                time.sleep(COLD_GAP_S)
                            start = time.perf_counter_ns()
                            for name, fn in stages:
                                t0 = time.perf_counter_ns()
                                fn(i)
                                times[p, name, mode].append((time.perf_counter_ns() - t0) / 1000.0)
                            whole[p, mode].append((time.perf_counter_ns() - start) / 1000.0)
                # the service's own entry point, cold, as the socket calls it
                handle: list[float] = []
                from app.wire.messages import parse_frame_fast
                for i in range(n_cold):
                    time.sleep(COLD_GAP_S)
                    t0 = time.perf_counter_ns()
                    svc.handle_values(*parse_frame_fast(texts[i]), t0)
                    handle.append((time.perf_counter_ns() - t0) / 1000.0)
                whole["service", "cold"] = handle
                return times, whole, [name for name, _ in paths["current"]], _sleep_or_spin(svc, texts, n_cold)
            finally:
                await svc.stop()

        times, whole, stage_names, gaps = asyncio.run(measure())

    def cell(v: list[float]) -> str:
        a = np.array(v[10:])
        return f"{np.median(a):.1f} / {np.percentile(a, 99):.1f}"

    rows = [f"| {name} | {cell(times['current', name, 'warm'])} | {cell(times['current', name, 'cold'])} | "
            f"{cell(times['previous', name, 'warm'])} | {cell(times['previous', name, 'cold'])} |"
            for name in stage_names]
    rows.append(f"| **all five** | {cell(whole['current', 'warm'])} | {cell(whole['current', 'cold'])} | "
                f"{cell(whole['previous', 'warm'])} | {cell(whole['previous', 'cold'])} |")

    def ratio(kind: str, other: str = "spinning") -> float:
        return float(np.median(gaps["sleeping", kind][10:]) / np.median(gaps[other, kind][10:]))

    slept, rehearsed = (float(np.median(gaps[m, "frame"][10:])) for m in ("sleeping", REHEARSED))

    cur, prev, svc_cold = (np.median(whole["current", "cold"][10:]), np.median(whole["previous", "cold"][10:]),
                           np.median(whole["service", "cold"][10:]))
    return "\n".join([
        "## The hot path, stage by stage (in process)",
        "",
        f"Command: `python -m bench --only hot_path`. A frame's stages in the service's order, each timed, "
        f"{n_warm} frames back to back (warm) and {n_cold} frames each after a {COLD_GAP_S * 1000:.0f} ms sleep "
        "(cold: the idle between frames at 200 Hz). The current path and the previous implementations (where "
        "still at hand: the pydantic parse, the precomputed-numpy network, Pinocchio's tool pose; the safety "
        "filter and driver are today's in both) alternate frame by frame in the same run. Shipped default "
        f"bundle, simulated Gen3, frames as in the latency bench. Load average at the start: {load_start:.2f}. "
        "Microseconds per frame, median / p99.",
        "",
        "| stage | current, warm | current, cold | previous, warm | previous, cold |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"- Cold frame, the five stages: {cur:.0f} us now against {prev:.0f} us with the previous parse, network "
        f"and tool pose. The service's own entry point, parse + `handle_values` (message, publish and live state "
        f"included), cold: median {svc_cold:.0f} us. That is what the server-side `latency_us` of the latency "
        "section times on the live socket, where it comes out lower: the socket's receive path, run just "
        "before it, leaves part of the interpreter warm.",
        "- A stage's cold cost tracks how much code it touches more than its arithmetic: that is why each stage "
        "is one compiled call (app/core/jit.py).",
        "",
        f"The gap between frames, slept, spun (`--busy-poll`, app/teleop/busy_poll.py) or slept with a rehearsal "
        f"before the frame (the prewarm, app/teleop/prewarm.py): the service's entry point "
        f"after a {COLD_GAP_S * 1000:.0f} ms gap spent in `time.sleep`, in a loop of `sched_yield` (touching no "
        f"memory, as the busy poller), first one then the other, or asleep but for `TeleopService.rehearse()` "
        f"{REHEARSAL_LEAD_S * 1000:.1f} ms before the frame, in blocks of {GAP_BLOCK} frames, the kinds "
        f"taking turns {GAP_BLOCKS} times (the CPU's state follows its recent history, so they are not interleaved "
        "frame by frame); then the network alone, called right after each frame (warm code and data either way).",
        "",
        "| gap spent | frame (parse + handle_values), us | network right after, us |",
        "|---|---|---|",
        *[f"| {mode} | {cell(gaps[mode, 'frame'])} | {cell(gaps[mode, 'network'])} |" for mode, _ in GAP_MODES],
        "",
        f"- After sleeping the frame takes {ratio('frame'):.1f}x as long as after spinning, and the warm call after "
        f"it {ratio('network'):.1f}x: a second ratio above 1 says the CPU itself runs slower after idling (a "
        "virtual CPU), not only that its caches are colder; a first ratio near 1 says spinning does not keep the "
        "caches warm (whatever else runs in the gap evicts them either way).",
        f"- Rehearsed {REHEARSAL_LEAD_S * 1000:.1f} ms before, the frame takes {rehearsed:.0f} us against "
        f"{slept:.0f} us after a plain sleep ({rehearsed / slept:.2f}x): what the prewarm buys, in process.",
    ])


if __name__ == "__main__":
    print(run(quick=True))
