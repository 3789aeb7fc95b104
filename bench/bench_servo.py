"""The servo loop in its own process, side by side in one run with the service before it (the control path on the
web server's event loop: `BASELINE`, checked out into bench/out/).

`python -m bench --only servo [--quick]`. One client streams 200 frames/s (`measure`) for `SECONDS` per row:

- the servo loop at 250 Hz (the kinematic arm's own rate) and at 1 kHz (`--servo-rate 1000 --control-rate-hz
  1000`), with its real-time priority (`SCHED_FIFO`, the default where permitted) and with `--no-realtime`, on a
  quiet machine;
- the same with the console in full use: three headless Chromium rendering `/scene/` (bench/scene_browsers.py), a
  recording on, a retrain running, the page's status socket and 20 REST reads a second (bench/page_readers.py);
- the baseline, quiet and in full use.

The measuring client runs at ordinary priority, as the web process's sockets do. Columns: frame sent -> its
target received on `/ws/robot` (ms); frame received -> the first command that uses it (the target's
`latency_us`, the servo loop's own clock); tick lateness over the row (`GET /api/health`'s `servo.late_us`, the
last 10 s); the frames mapped, superseded (a newer frame came in the same tick: only the newest is mapped) and
lost (never reached the loop).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np

from bench.bench_latency import _angles, _free_port, _serving
from bench.console_load import Browsers, PageReaders, _wait_scene

ROOT = Path(__file__).resolve().parents[1]
#: The last commit with the control path on the web server's event loop (main before the servo loop landed).
BASELINE = "6d1ca7a"
SECONDS = 10.0
RATE_HZ = 200.0
CHROMIUM = os.environ.get("EMBODY_CHROMIUM", "/usr/bin/chromium")
SERVO_RATES = {250: [], 1000: ["--servo-rate", "1000", "--control-rate-hz", "1000"]}
#: issue 28's bounds: (tick lateness p99, max) in ms with priority and the console in full use
LATENESS_MS = {250: (0.5, 4.0), 1000: (0.25, 2.0)}
QUIET_NO_REALTIME_P99_MS = 1.0
SENT_TO_TARGET_P99_MS = 2.0


def _baseline_tree() -> Path:
    """`BASELINE` checked out (once) into bench/out/, for its `embody serve`."""
    tree = ROOT / "bench" / "out" / f"main-{BASELINE}"
    if not (tree / "app").is_dir():
        tree.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--force", str(tree), BASELINE],
                       check=True, capture_output=True)
    return tree


@contextlib.contextmanager
def _server(extra: list[str], viser: bool, tree: Path | None = None) -> Iterator[int]:
    """`embody serve` from this tree (or `tree`: the baseline) on a free port, with its own models and
    recordings folders; yields the port once it answers."""
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="embody-bench-") as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "models").mkdir()
        (tmp / "models" / "default.safetensors").write_bytes((ROOT / "models" / "default.safetensors").read_bytes())
        env = {**os.environ, "EMBODY_MODELS_DIR": str(tmp / "models"), "EMBODY_RECORDINGS_DIR": str(tmp),
               "OMP_NUM_THREADS": "1"}
        if tree is not None:
            env["PYTHONPATH"] = str(tree)
        scene = ["--viser-port", str(_free_port())] if viser else ["--no-viser"]
        args = ["-m", "app.cli", "serve", *scene, "--port", str(port), "--log-level", "warning", *extra]
        with _serving(args, port, env, cwd=tree):
            _wait_health(port)
            if viser:
                _wait_scene(port)
            yield port


def _wait_health(port: int, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).status_code == 200:
                return
        time.sleep(0.3)
    raise TimeoutError("the service did not answer")


async def measure(port: int, seconds: float, rate_hz: float = RATE_HZ) -> dict:
    """Stream `rate_hz` frames for `seconds`; what each frame became."""
    import websockets

    n = int(rate_hz * seconds)
    sent_at = np.full(n, np.nan)
    got_at = np.full(n, np.nan)
    server_us = np.full(n, np.nan)
    late_us: list[float] = []
    superseded: set[int] = set()
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.5)

        async def receive() -> None:
            async for text in robot:
                t = time.perf_counter()
                msg = json.loads(text)
                seq = msg.get("seq")
                if msg.get("type") == "target" and isinstance(seq, int) and 0 <= seq < n:
                    got_at[seq], server_us[seq] = t, msg["latency_us"]
                    superseded.update(msg.get("superseded") or ())
                    if msg.get("late_us") is not None:
                        late_us.append(msg["late_us"])

        async def drain() -> None:
            async for _ in op:
                pass

        tasks = [asyncio.create_task(receive()), asyncio.create_task(drain())]
        start = time.perf_counter() + 0.05
        for i in range(n):
            delay = start + i / rate_hz - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent_at[i] = time.perf_counter()
            await op.send(json.dumps({"type": "frame", "seq": i, "angles": _angles(i, rate_hz)}))
        await asyncio.sleep(1.0)
        for task in tasks:
            task.cancel()
    lat = (got_at - sent_at) * 1e3
    mapped = ~np.isnan(got_at)
    health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).json()
    servo = health.get("servo") or {}
    return {"n": n, "mapped": int(mapped.sum()), "superseded": len(superseded),
            "lost": n - int(mapped.sum()) - len(superseded),
            "p50": float(np.percentile(lat[mapped], 50)), "p99": float(np.percentile(lat[mapped], 99)),
            "max": float(lat[mapped].max()),
            "cmd_p50_us": float(np.nanpercentile(server_us, 50)), "cmd_p99_us": float(np.nanpercentile(server_us, 99)),
            "late": servo.get("late_us"), "overruns": servo.get("overruns"), "rate_hz": servo.get("rate_hz"),
            "priority": (health.get("realtime") or {}).get("policy")}


@contextlib.contextmanager
def full_use(port: int) -> Iterator[dict]:
    """The console in full use on a running service with the scene: three browsers rendering it, a recording, a
    retrain, the page's status socket and 20 REST reads a second. Yields what failed to start (or {})."""
    base = f"http://127.0.0.1:{port}"
    rec = httpx.post(f"{base}/api/recordings", json={"name": "bench"}).json()["id"]
    job = httpx.post(f"{base}/api/training", json={"kind": "mapper", "steps": 200_000}, timeout=30).json()["id"]
    problems: dict = {}
    try:
        time.sleep(3.0)  # the retrain past its start-up
        with Browsers(port, 3) as browsers, PageReaders(port, 20.0):
            if browsers.error:
                problems["browsers"] = browsers.error
            yield problems
    finally:
        httpx.delete(f"{base}/api/training/{job}")
        httpx.post(f"{base}/api/recordings/{rec}/stop")


def _ms(us: float | None) -> str:
    return "-" if us is None else f"{us / 1000:.3f}"


def _row(label: str, r: dict) -> str:
    late = r["late"]
    lateness = "-" if not late else f"{_ms(late['p50'])} / {_ms(late['p99'])} / {_ms(late['max'])}"
    return (f"| {label} | {r['p50']:.2f} / {r['p99']:.2f} / {r['max']:.1f} | {r['cmd_p50_us'] / 1000:.2f} / "
            f"{r['cmd_p99_us'] / 1000:.2f} | {lateness} | {r['overruns'] if r['overruns'] is not None else '-'} | "
            f"{r['mapped']} / {r['superseded']} / {r['lost']} |")


def _judge(rows: dict[str, dict]) -> list[str]:
    out = []
    for rate, (p99, peak) in LATENESS_MS.items():
        r = rows.get(f"servo {rate} Hz, full use")
        if r and r["late"]:
            ok = r["late"]["p99"] / 1000 <= p99 and r["late"]["max"] / 1000 <= peak
            out.append(f"- tick lateness at {rate} Hz, full use, priority {r['priority']}: p99 {_ms(r['late']['p99'])} "
                       f"ms (<= {p99}), max {_ms(r['late']['max'])} ms (<= {peak}): {'met' if ok else '**missed**'}")
    for rate in SERVO_RATES:
        r = rows.get(f"servo {rate} Hz, --no-realtime, quiet")
        if r and r["late"]:
            ok = r["late"]["p99"] / 1000 <= QUIET_NO_REALTIME_P99_MS
            out.append(f"- tick lateness at {rate} Hz, --no-realtime, quiet: p99 {_ms(r['late']['p99'])} ms (<= "
                       f"{QUIET_NO_REALTIME_P99_MS}): {'met' if ok else '**missed**'}")
    for label, r in rows.items():
        if not label.startswith("servo"):
            continue
        period = 1000.0 / r["rate_hz"]
        ok = r["cmd_p50_us"] / 1000 <= period / 2 + 0.3 and r["cmd_p99_us"] / 1000 <= period + 1.0
        out.append(f"- frame received -> first command, {label}: p50 {r['cmd_p50_us'] / 1000:.2f} ms (<= "
                   f"{period / 2 + 0.3:.2f}), p99 {r['cmd_p99_us'] / 1000:.2f} ms (<= {period + 1:.2f}): "
                   f"{'met' if ok else '**missed**'}; {r['lost']} lost")
    for rate in SERVO_RATES:
        r = rows.get(f"servo {rate} Hz, full use")
        if r:
            ok = r["p99"] <= SENT_TO_TARGET_P99_MS
            out.append(f"- frame sent -> target received at 200 Hz, servo {rate} Hz, full use: p99 {r['p99']:.2f} ms "
                       f"(<= {SENT_TO_TARGET_P99_MS}): {'met' if ok else '**missed**'}")
    return out


def run(quick: bool = False) -> str:
    seconds = 4.0 if quick else SECONDS
    have_browser = shutil.which(CHROMIUM) is not None
    rows: dict[str, dict] = {}
    notes: list[str] = []
    load_start = os.getloadavg()
    for rate, extra in SERVO_RATES.items():
        for tag, prio in (("", []), (", --no-realtime", ["--no-realtime"])):
            with _server([*extra, *prio], viser=True) as port:
                time.sleep(2.0)
                rows[f"servo {rate} Hz{tag}, quiet"] = asyncio.run(measure(port, seconds))
                if have_browser:
                    with full_use(port) as problems:
                        rows[f"servo {rate} Hz{tag}, full use"] = asyncio.run(measure(port, seconds))
                    notes += [f"servo {rate} Hz{tag}: {k}: {v}" for k, v in problems.items()]
    tree = _baseline_tree()
    with _server([], viser=True, tree=tree) as port:
        time.sleep(2.0)
        rows["baseline, quiet"] = asyncio.run(measure(port, seconds))
        if have_browser:
            with full_use(port) as problems:
                rows["baseline, full use"] = asyncio.run(measure(port, seconds))
            notes += [f"baseline: {k}: {v}" for k, v in problems.items()]
    head = [
        "## The servo loop against the service before it",
        "",
        f"Command: `python -m bench --only servo` ({seconds:.0f} s per row, 200 frames/s). The baseline is {BASELINE} "
        "(the control path on the web server's event loop), run from a checkout of its own in the same run. Full "
        "use: three headless Chromium rendering `/scene/`, a recording, a retrain, the page's status socket and 20 "
        "REST reads/s. Load average at the start "
        f"{load_start[0]:.2f}.",
        "",
        "| row | frame sent -> target, ms p50 / p99 / max | frame received -> command, ms p50 / p99 | tick "
        "lateness, ms p50 / p99 / max | ticks skipped | frames mapped / superseded / lost |",
        "|---|---|---|---|---|---|",
    ]
    body = [_row(label, r) for label, r in rows.items()]
    if not have_browser:
        notes.append(f"no browser at {CHROMIUM}: the full-use rows were not measured")
    judged = ["", "Issue 28's figures:", "", *_judge(rows)]
    return "\n".join(head + body + judged + ([""] + [f"- {n}" for n in notes] if notes else [])) + "\n"
