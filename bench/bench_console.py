"""The console's costs: scene joint updates, a whole render tick under a 200 Hz stream, and the recorder's tap.

- Joint updates: `UrdfView.set` (only the driven joints' rotations) against ViserUrdf's `update_cfg` (every link
  through yourdfpy), for the Gen3 (7 joints) and the human figure (8 of its 36 joints), side by side.
- Render: a served console (the scene's process, no browser) while a client streams 200 frames/s; its render
  rate, cost per render and lag behind the target.
- Recorder tap: what the hot path pays per message while a recording runs (stamp + non-blocking enqueue), and the
  writer thread's sustained rate.
"""

from __future__ import annotations

import asyncio
import os
import socket
import tempfile
import time
from pathlib import Path

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(seconds: list[float]) -> tuple[float, float]:
    a = np.asarray(seconds) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def _joint_updates(n: int) -> list[str]:
    import viser

    from app.console.human import ARM_JOINTS, human_urdf_path
    from app.console.urdf_view import UrdfView, load_urdf
    from app.robots.description import get_robot

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    rows = []
    try:
        desc = get_robot("gen3")
        robot = UrdfView(server, load_urdf(desc.urdf_path), "/robot", desc.joint_names)
        path = human_urdf_path()
        human = UrdfView(server, load_urdf(path, {"example-robot-data": path.parents[3]}), "/human", ARM_JOINTS)
        rng = np.random.default_rng(0)
        for label, view, dof in (("Gen3", robot, 7), ("human figure", human, 8)):
            full = np.zeros(len(view._urdf.actuated_joint_names))
            fast, slow = [], []
            for _ in range(n):
                q = rng.uniform(-1.0, 1.0, dof)
                t0 = time.perf_counter()
                view.set(q)
                fast.append(time.perf_counter() - t0)
                full[view._full_index] = q
                t0 = time.perf_counter()
                view._viz.update_cfg(full)
                slow.append(time.perf_counter() - t0)
            (f50, f99), (s50, s99) = _stats(fast), _stats(slow)
            rows.append(f"| {label} | {f50:.2f} / {f99:.2f} | {s50:.2f} / {s99:.2f} | {s50 / f50:.1f}x |")
    finally:
        server.stop()
    return rows


def _render_tick(seconds: float) -> dict[str, float]:
    import websockets

    from tests.live import run_server, server_settings
    from tests.recording.bundles import ensure_bundle
    from tests.teleop.helpers import frame, wave

    with tempfile.TemporaryDirectory() as tmp:
        ensure_bundle(Path(tmp) / "models")
        with run_server(server_settings(Path(tmp), viser=True, viser_port=_free_port())) as live:
            host = live.app.state.console  # the scene runs in its own process; it reports once a second
            host.wait_ready(90)

            async def stream() -> None:
                async with websockets.connect(live.operator_url) as op:
                    await op.recv()
                    t0 = time.perf_counter()
                    for seq in range(int(seconds * 200)):
                        await asyncio.sleep(max(0.0, t0 + seq / 200 - time.perf_counter()))
                        await op.send(frame(seq, wave(seq, 200.0)))

            time.sleep(1.2)
            before, t0 = host.last_stats, time.perf_counter()
            asyncio.run(stream())
            time.sleep(1.2)
            after = host.last_stats
            dt = time.perf_counter() - t0 - 1.2
            frames = after.frames - before.frames
            return {"rate": frames / dt, "ms": after.mean_ms, "cpu_ms": after.cpu_ms, "frames_in": int(seconds * 200),
                    "lag_p50": after.lag_ms_p50, "lag_max": after.lag_ms_max}


def _recorder(n: int) -> dict[str, float]:
    from app.recording.recorder import Recorder
    from app.recording.store import read_messages

    msg = {"type": "frame", "seq": 0, "t": 0.0, "angles": [1.0] * 12, "recv_t": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        rec = Recorder(path, name="bench", kind="teleop", meta={})
        taps = []
        start = time.perf_counter()
        for i in range(n):
            t0 = time.perf_counter_ns()
            rec.tap("/operator/frame", {**msg, "seq": i})
            taps.append(time.perf_counter_ns() - t0)
        enqueue_s = time.perf_counter() - start
        rec.stop()
        total_s = time.perf_counter() - start
        written = sum(1 for _ in read_messages(path))
        size = path.stat().st_size
    a = np.asarray(taps) / 1e3
    return {"p50_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "enqueue_s": enqueue_s,
            "rate": n / total_s, "written": written, "n": n, "bytes_per_msg": size / max(1, written)}


def run(quick: bool) -> str:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rows = _joint_updates(100 if quick else 400)
    tick = _render_tick(2.0 if quick else 6.0)
    rec = _recorder(20_000 if quick else 100_000)
    load = os.getloadavg()[0]
    return "\n".join([
        "## Console: scene updates, render tick, recorder",
        "",
        f"`python -m bench --only console{' --quick' if quick else ''}` (load average {load:.1f} at the end).",
        "",
        "Scene joint update per call, ms (median / p99), side by side:",
        "",
        "| figure | UrdfView.set (driven joints only) | ViserUrdf.update_cfg (every link) | ratio |",
        "|---|---|---|---|",
        *rows,
        "",
        f"The scene's process while a client streams {tick['frames_in']} frames at 200 Hz: {tick['rate']:.1f} "
        f"renders/s (target 30, independent of the input rate), {tick['ms']:.2f} ms per render, "
        f"{tick['cpu_ms']:.2f} ms of it the render thread's own CPU time (robot, ghost, "
        f"operator figure, trail and panel when theirs changed), lag behind the target p50 {tick['lag_p50']:.1f} ms, "
        f"max {tick['lag_max']:.1f} ms (target <= 50 ms).",
        "",
        f"Recorder: the hot path's tap costs {rec['p50_us']:.1f} us median, {rec['p99_us']:.1f} us p99 per message "
        f"(stamp + non-blocking enqueue); the writer thread wrote {rec['written'] - 1} of {rec['n']} messages "
        f"(+ /meta) at {rec['rate']:.0f} messages/s end to end, {rec['bytes_per_msg']:.0f} bytes each (JSON, "
        "uncompressed, flushed every 0.25 s).",
        "",
        "Why: ViserUrdf recomputes every link through yourdfpy per call; writing only the driven joints' quaternions "
        "keeps both figures well inside a 33 ms tick on a shared 2-core machine. The tap never blocks: a full queue "
        "counts a drop instead of stalling the robot.",
    ])

