"""End-to-end loopback latency: frame sent on /ws/operator -> target received on /ws/robot.

One client sends at 200 Hz and at 1 kHz, against the service (`embody serve --no-viser` in its own process,
its servo loop in one more: as it ships (the kinematic arm's 250 Hz), at a 1 kHz servo rate, with collision
checking off, on asyncio's event loop instead of uvloop, and on the physics arm, `--driver mujoco`, 1 kHz) and,
side by side in the same run, against a bare websockets relay (bench/relay.py: receive, forward, nothing else),
the floor of this machine and stack. Then at 200 Hz while a mapper retrain runs, with the One Euro smoothing,
and the throughput (frames per second, sent as fast as the server answers). A frame that arrives in the same
servo tick as a newer one is superseded (only the newest is mapped): the rows count those apart from the lost.
`python -m bench --only latency` (`--quick`: 5 s per run). The servo loop's own figures (tick lateness, the
console in full use, the service before the servo loop): bench/bench_servo.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NEUTRAL = [0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return
        time.sleep(0.1)
    raise TimeoutError("server did not start")


@contextlib.contextmanager
def _serving(args: list[str], port: int, env: dict | None = None, cwd: Path | None = None):
    """Run `python ARGS` from the repository root (or `cwd`) until the block ends; yields once `port` accepts."""
    proc = subprocess.Popen([sys.executable, *args], cwd=cwd or ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        _wait_port(port, proc)
        yield port
    finally:
        proc.terminate()
        proc.wait(10)


@contextlib.contextmanager
def service(extra: list[str] | None = None, env: dict | None = None, viser: bool = False):
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="embody-bench-") as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "models").mkdir()
        (tmp / "models" / "default.safetensors").write_bytes(
            (ROOT / "models" / "default.safetensors").read_bytes())
        # The flood limit (2,000 frames/s) would refuse the throughput run's frames: lift it for the benchmark.
        environ = {**os.environ, "EMBODY_MODELS_DIR": str(tmp / "models"), "EMBODY_RECORDINGS_DIR": str(tmp),
                   "OMP_NUM_THREADS": "1", "EMBODY_MAX_FRAME_RATE_HZ": "1000000", **(env or {})}
        scene = ["--viser-port", str(_free_port())] if viser else ["--no-viser"]
        args = ["-m", "app.cli", "serve", *scene, "--port", str(port), "--log-level", "warning", *(extra or [])]
        with _serving(args, port, environ):
            yield port


@contextlib.contextmanager
def relay(compression: bool = False, uvloop: bool = False):
    port = _free_port()
    with _serving(["-m", "bench.relay", "--port", str(port), *(["--compression"] if compression else []),
                   *(["--uvloop"] if uvloop else [])], port):
        yield port


def _angles(seq: int, rate: float) -> list[float]:
    t = seq / rate
    a = list(NEUTRAL)
    a[3] += 20 * np.sin(0.7 * t)
    a[5] += 25 * np.sin(0.5 * t)
    a[8] += 20 * np.sin(0.9 * t)
    return [round(float(x), 3) for x in a]


async def measure(port: int, rate_hz: float, seconds: float) -> dict:
    """Send at `rate_hz` for `seconds`; return latency stats (ms) and server-side latency_us."""
    import websockets

    n = int(rate_hz * seconds)
    frames = [json.dumps({"type": "frame", "seq": i, "angles": _angles(i, rate_hz)}) for i in range(n)]
    sent_at = np.zeros(n)
    got_at = np.full(n, np.nan)
    server_us = np.full(n, np.nan)
    superseded: set[int] = set()
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.3)
        done = asyncio.Event()

        async def receive() -> None:
            count = 0
            async for text in robot:
                t = time.perf_counter()
                msg = json.loads(text)
                seq = msg.get("seq")
                if msg.get("type") in ("target", "frame") and isinstance(seq, int) and 0 <= seq < n:
                    superseded.update(msg.get("superseded") or ())
                    if np.isnan(got_at[seq]):
                        got_at[seq] = t
                        server_us[seq] = msg.get("latency_us", np.nan)
                        count += 1
                    if seq == n - 1:
                        done.set()
                        return

        async def drain_operator() -> None:
            async for _ in op:
                pass

        rx = asyncio.create_task(receive())
        drain = asyncio.create_task(drain_operator())
        start = time.perf_counter() + 0.05
        period = 1.0 / rate_hz
        for i in range(n):
            # Sleep (never spin: the receiving task shares this loop) until the frame is due; a late frame goes
            # at once, and its latency is measured from when it was actually sent.
            delay = start + i * period - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent_at[i] = time.perf_counter()
            await op.send(frames[i])
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(done.wait(), 3.0)
        rx.cancel()
        drain.cancel()
    return _stats([(got_at - sent_at) * 1000.0], [server_us], len(superseded))


def _stats(latencies_ms: list[np.ndarray], server_us: list[np.ndarray], superseded: int = 0) -> dict:
    """Pooled statistics of one or more runs (each run's frames: latency in ms, NaN = no target of its own)."""
    lat = np.concatenate(latencies_ms)
    srv = np.concatenate(server_us)
    ok = ~np.isnan(lat)
    has_srv = np.isfinite(srv).any()
    return {"n": int(lat.size), "lost": int((~ok).sum()) - superseded, "superseded": superseded,
            "p50": float(np.median(lat[ok])),
            "p99": float(np.percentile(lat[ok], 99)), "max": float(lat[ok].max()),
            "server_p50_us": float(np.nanmedian(srv)) if has_srv else float("nan"),
            "server_p99_us": float(np.nanpercentile(srv, 99)) if has_srv else float("nan"),
            "run_p50s": [float(np.nanmedian(x)) for x in latencies_ms], "_lat": latencies_ms, "_srv": server_us}


def _pool(runs: list[dict]) -> dict:
    return _stats([x for r in runs for x in r["_lat"]], [x for r in runs for x in r["_srv"]],
                  sum(r["superseded"] for r in runs))


async def throughput(port: int, n: int = 5000) -> float:
    """Frames per second with a window of 32 frames in flight (send as fast as targets come back)."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.3)
        frames = [json.dumps({"type": "frame", "seq": i, "angles": _angles(i, 1000.0)}) for i in range(n)]
        window = asyncio.Semaphore(32)
        received = 0
        done = asyncio.Event()

        async def answered(ws, marker: str) -> None:  # a target, or a refusal, frees a place in the window
            nonlocal received
            async for text in ws:
                if marker in text:
                    received += 1
                    window.release()
                    if received == n:
                        done.set()
                        return

        rx = asyncio.create_task(answered(robot, '"target"'))
        rf = asyncio.create_task(answered(op, '"error"'))
        t0 = time.perf_counter()
        for text in frames:
            await window.acquire()
            await op.send(text)
        await asyncio.wait_for(done.wait(), 60)
        elapsed = time.perf_counter() - t0
        rx.cancel()
        rf.cancel()
    return n / elapsed


def _row(label: str, r: dict) -> str:
    runs = " / ".join(f"{x:.3f}" for x in r["run_p50s"])
    return (f"| {label} | {r['n']} | {r['superseded']} | {r['lost']} | {r['p50']:.3f} | {r['p99']:.3f} | "
            f"{r['max']:.2f} | {runs} | {r['server_p50_us']:.0f} | {r['server_p99_us']:.0f} |")


def _start_retrain(port: int) -> str:
    import httpx

    r = httpx.post(f"http://127.0.0.1:{port}/api/training", json={"kind": "mapper", "steps": 200_000}, timeout=10)
    r.raise_for_status()
    return r.json()["id"]


ROUNDS = 3  # the relay and the service alternate, so a change in the machine's load hits both alike


ROUNDS = 3  # the relay and the services alternate, so a change in the machine's load hits them alike
ARMS = {  # label -> (flags, environment)
    "service (servo 250 Hz)": ([], {}),
    "service, servo 1 kHz": (["--servo-rate", "1000", "--control-rate-hz", "1000"], {}),
    "service, collision checking off": ([], {"EMBODY_COLLISION": "false"}),
    "service on asyncio's loop": ([], {"EMBODY_EVENT_LOOP": "asyncio"}),
    "service, --driver mujoco (servo 1 kHz)": ([], {"EMBODY_DRIVER": "mujoco"}),
}


def run(quick: bool = False) -> str:
    s200, s1k = (5.0, 5.0) if quick else (15.0, 9.0)  # per configuration, split into ROUNDS runs
    load_start = os.getloadavg()
    results: dict[str, dict[int, list[dict]]] = {}
    with contextlib.ExitStack() as stack:
        ports = {"relay (floor)": stack.enter_context(relay(uvloop=True))}
        for label, (flags, env) in ARMS.items():
            ports[label] = stack.enter_context(service(flags, env=env))
        time.sleep(3.0)
        for _ in range(ROUNDS):
            for rate, seconds in ((200, s200), (1000, s1k)):
                for label, port in ports.items():
                    results.setdefault(label, {}).setdefault(rate, []).append(
                        asyncio.run(measure(port, rate, seconds / ROUNDS)))
        sport = ports["service (servo 250 Hz)"]
        job = _start_retrain(sport)
        time.sleep(3.0)
        retrain = asyncio.run(measure(sport, 200, s200 / ROUNDS))
        import httpx

        httpx.delete(f"http://127.0.0.1:{sport}/api/training/{job}")
        fps = asyncio.run(throughput(sport))
    with service(env={"EMBODY_SMOOTHING": "one_euro"}) as eport:
        time.sleep(2.0)
        smoothing = asyncio.run(measure(eport, 200, s200 / ROUNDS))
    rows = [_row(f"{label}, {rate} Hz", _pool(runs)) for rate in (200, 1000)
            for label, by_rate in results.items() for runs in [by_rate[rate]]]
    rows.append(_row("service (servo 250 Hz), 200 Hz, a retrain running", retrain))
    rows.append(_row("service, One Euro smoothing (EMBODY_SMOOTHING=one_euro), 200 Hz", smoothing))
    return "\n".join([
        "## End-to-end latency",
        "",
        "Command: `python -m bench --only latency`. Frame sent on `/ws/operator` -> target received on `/ws/robot`, "
        "loopback, ms; server = the target's `latency_us` (frame received -> the servo loop's command that used "
        f"it), us. The relay and every service run side by side, the client taking turns in {ROUNDS} rounds "
        f"({s200:.0f} s at 200 Hz, {s1k:.0f} s at 1 kHz in all, per row). Load average at the start "
        f"{load_start[0]:.2f}.",
        "",
        "| configuration | frames | superseded | lost | p50 | p99 | max | p50 per round | server p50 us | "
        "server p99 us |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Throughput (32 frames in flight, the default service): {fps:.0f} frames/s.",
    ]) + "\n"
