"""End-to-end latency with the console in use, side by side in one run with the bare relay and the no-scene
service.

`python -m bench --only console_latency [--quick]`. 200 frames/s from one client (bench_latency.measure),
against: the bare relay; `embody serve --no-viser`; `embody serve` (the scene in its own process) with no
browser, with one and with three headless Chromium rendering `/scene/` (Debian's /usr/bin/chromium through
Playwright; skipped rows say so), a browser that connects and reloads the scene during the stream, a recording
on, a retrain running, and all of them at once; the same with `--realtime` (the control path at SCHED_FIFO,
and the measuring client raised the same way, as `embody replay --realtime` raises a source on the service's
machine; one row with the client at ordinary priority beside it); the first target's rows, one browser and the
reloading browser again with `--control-slice-us 0` (the control path at the kernel's own scheduler slice
instead of the default's 0.5 ms, app/core/sched_slice.py); `--busy-poll --cpu N` with the console on and one
browser. The browsers and the scene readers run in processes of their own (bench/scene_browsers.py,
bench/scene_readers.py): nothing of theirs shares the measuring client's interpreter. Issue 14's first target
has rows of its own at 200 Hz and at 1 kHz, beside the relay's and `--no-viser`'s at both rates: three scene
clients that stay connected and read (bench/scene_readers.py, a process of their own, through `/scene/`, no
rendering), a recording on and a retrain running, in the default mode. Each row also gives the scene's own
rate and its lag behind the target (p50, p99 and max over its last 300 renders, 10 s at 30 Hz), as the scene
reports them in `/api/health`. Below the table, the two targets judged: that one (p99 <= 2 ms at 200 Hz and <=
5 ms at 1 kHz, p50 <= the relay's + 0.3 ms, server-side latency_us p50 <= 150 us, no frame lost), and the
browser target (one headless Chromium rendering the scene on the same machine: p99 <= 5 ms at 200 Hz, no frame
lost) for the default priority and for `--realtime`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator

import httpx

from app.core.realtime import raise_priority
from bench.bench_latency import _row, _start_retrain, measure, relay, service

CHROMIUM = os.environ.get("EMBODY_CHROMIUM", "/usr/bin/chromium")
BROWSER_P99_MS = 5.0  # issue 14: with a headless Chromium rendering the scene on the same machine
# issue 14's first target: three scene clients, a recording and a retrain, the default mode
CLIENTS_P99_MS = {200: 2.0, 1000: 5.0}
CLIENTS_P50_OVER_RELAY_MS = 0.3
CLIENTS_SERVER_P50_US = 150.0
RATES = {200: "", 1000: ", 1 kHz"}  # the rows' labels say a rate other than 200 Hz


def _wait_scene(port: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).json().get("scene_path"):
                return
        time.sleep(0.3)
    raise TimeoutError("the scene's process did not start")


def _scene(port: int) -> str:
    """The scene column: its rate and lag, and whether a busy-polling service's spin was paused (on two CPUs or
    fewer it pauses while a retrain runs or a browser here has the scene open: app/teleop/busy_poll.py)."""
    health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).json()
    scene = health.get("scene") or {}
    if not scene:
        return "-"
    paused = "; the spin paused" if (health.get("busy_poll") or {}).get("paused") else ""
    return (f"{scene['rate_hz']:.0f} Hz, lag p50 {scene['lag_ms_p50']:.0f} / p99 {scene['lag_ms_p99']:.0f} / "
            f"max {scene['lag_ms_max']:.0f} ms{paused}")


class Browsers:
    """`n` headless Chromium pages on `/scene/`, driven by bench/scene_browsers.py in a process of its own;
    `reload_every` > 0: the first page reloads the scene that often (a browser reconnecting mid-stream)."""

    def __init__(self, port: int, n: int, reload_every: float = 0.0) -> None:
        self.args = [sys.executable, "-m", "bench.scene_browsers", str(port), str(n), str(reload_every)]
        self.error: str | None = None
        self.reloads = 0

    def __enter__(self) -> Browsers:
        self.proc = subprocess.Popen(self.args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        first = self.proc.stdout.readline().strip()  # type: ignore[union-attr]
        if first != "ready":  # what failed, as JSON (or nothing: the process died)
            self.proc.kill()
            self.proc.communicate()
            self.error = json.loads(first)["error"] if first.startswith("{") else "the browsers' process died"
        return self

    def __exit__(self, *exc: object) -> None:
        if self.error is not None:
            return
        try:
            out, _ = self.proc.communicate(timeout=60)  # closing stdin ends them
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        lines = out.strip().splitlines()
        result = json.loads(lines[-1]) if lines else {"reloads": 0, "error": "the browsers' process printed nothing"}
        self.reloads, self.error = result["reloads"], result["error"]


class Readers:
    """`n` scene clients that stay connected and read everything Viser sends (bench/scene_readers.py, in a process
    of their own), through the app's `/scene/`; entered once each has received the whole scene."""

    def __init__(self, port: int, n: int) -> None:
        self.url, self.n = f"ws://127.0.0.1:{port}/scene", n
        self.read: list[int] = []

    def __enter__(self) -> Readers:
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.scene_readers", self.url, str(self.n)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "ready":  # type: ignore[union-attr]
            self.proc.kill()
            raise RuntimeError(f"the {self.n} scene clients did not receive the scene")
        return self

    def __exit__(self, *exc: object) -> None:
        out, _ = self.proc.communicate(timeout=30)  # closing stdin ends them
        lines = out.strip().splitlines()
        self.read = json.loads(lines[-1]) if lines else []


def _measure(port: int, seconds: float, rate: int = 200) -> dict:
    return asyncio.run(measure(port, rate, seconds))


def _measure_raised(port: int, seconds: float, rate: int = 200) -> dict:
    """`_measure` with this thread (the measuring client: the operator's sender and the robot's reader) raised as
    `--realtime` raises the service's control path, and `embody replay --realtime` a source on its machine."""
    raise_priority()
    try:
        return _measure(port, seconds, rate)
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, 0)


@contextlib.contextmanager
def _first_target_load(port: int, name: str) -> Iterator[Readers]:
    """Issue 14's first target's load on a running service with the scene: a recording (called `name`), a retrain
    and three scene clients that stay connected and read; yields the clients (their `read` is set once they leave)
    and stops the recording and the retrain after."""
    base = f"http://127.0.0.1:{port}"
    rec = httpx.post(f"{base}/api/recordings", json={"name": name}).json()["id"]
    job = _start_retrain(port)
    try:
        time.sleep(3.0)  # the retrain past its start-up
        with Readers(port, 3) as readers:
            yield readers
    finally:
        httpx.delete(f"{base}/api/training/{job}")
        httpx.post(f"{base}/api/recordings/{rec}/stop")


def _judge_clients(rate: int, r: dict, floor: dict) -> str:
    """Issue 14's first target for one rate: each part, then met or what missed."""
    p50_limit = floor["p50"] + CLIENTS_P50_OVER_RELAY_MS
    parts = {"p99": r["p99"] <= CLIENTS_P99_MS[rate], "p50": r["p50"] <= p50_limit,
             "server p50": r["server_p50_us"] <= CLIENTS_SERVER_P50_US, "lost": r["lost"] == 0}
    missed = [k for k, ok in parts.items() if not ok]
    return (f"- {rate} Hz: p99 {r['p99']:.2f} ms (<= {CLIENTS_P99_MS[rate]:.0f}), p50 {r['p50']:.3f} ms (<= relay "
            f"{floor['p50']:.3f} + {CLIENTS_P50_OVER_RELAY_MS}), server p50 {r['server_p50_us']:.0f} us (<= "
            f"{CLIENTS_SERVER_P50_US:.0f}), {r['lost']} lost: " + ("met" if not missed else
                                                                 f"**missed** ({', '.join(missed)})"))


def run(quick: bool = False) -> str:
    seconds = 5.0 if quick else 10.0  # per row: 20 rows with the browsers
    have_browser = shutil.which(CHROMIUM) is not None
    load_start = os.getloadavg()
    t_start = time.monotonic()
    rows: list[str] = []
    notes: list[str] = []
    browser_rows: dict[str, dict] = {}  # priority -> the one-browser row's result
    floor: dict[int, dict] = {}  # rate -> the relay's result
    clients: dict[int, dict] = {}  # rate -> the first target's row

    def row(label: str, result: dict, port: int | None = None) -> None:
        rows.append(_row(label, result) + (f" {_scene(port)} |" if port else " - |"))

    with relay() as rport:
        for rate, tag in RATES.items():
            floor[rate] = _measure(rport, seconds, rate)
            row(f"relay (floor){tag}", floor[rate])
    with service() as sport:
        for rate, tag in RATES.items():
            row(f"service --no-viser{tag}", _measure(sport, seconds, rate))
    for label, env in (("", None), (" --realtime", {"EMBODY_REALTIME": "true"})):
        measure_ = _measure_raised if label else _measure
        with service(viser=True, env=env) as port:
            _wait_scene(port)
            time.sleep(2.0)
            row(f"service{label} + scene, no browser", measure_(port, seconds), port)
            if not label:
                job = _start_retrain(port)
                time.sleep(3.0)
                row("service + scene, a retrain running", measure_(port, seconds), port)
                httpx.delete(f"http://127.0.0.1:{port}/api/training/{job}")
                rec = httpx.post(f"http://127.0.0.1:{port}/api/recordings", json={"name": "bench"}).json()["id"]
                row("service + scene, recording on", measure_(port, seconds), port)
                httpx.post(f"http://127.0.0.1:{port}/api/recordings/{rec}/stop")
                with _first_target_load(port, "bench-clients") as readers:
                    for rate, tag in RATES.items():
                        clients[rate] = measure_(port, seconds, rate)
                        row(f"service + scene, 3 reading scene clients, recording, retrain{tag}", clients[rate], port)
                notes.append(f"- The 3 reading scene clients read {sum(readers.read) / 1e6:.1f} MB in all.")
            if not have_browser:
                continue
            for n in (1, 3):
                with Browsers(port, n) as b:
                    result = measure_(port, seconds)
                    row(f"service{label} + scene, {n} headless browser(s)" + (f" ({b.error})" if b.error else ""),
                        result, port)
                    if n == 1 and not b.error:
                        browser_rows[label.strip() + " (the client too)" if label else "default priority"] = result
            if label:
                with Browsers(port, 1) as b:
                    result = _measure(port, seconds)
                    row(f"service{label} + scene, 1 headless browser, the client at ordinary priority", result, port)
                    if not b.error:
                        browser_rows[f"{label.strip()} (the client at ordinary priority)"] = result
            with Browsers(port, 1, reload_every=1.5) as b:
                result = measure_(port, seconds)
            row(f"service{label} + scene, a browser reloading the scene every 1.5 s ({b.reloads} reloads)",
                result, port)  # the count comes when the browsers' process ends
            job = _start_retrain(port)
            rec = httpx.post(f"http://127.0.0.1:{port}/api/recordings", json={"name": "bench-all"}).json()["id"]
            time.sleep(3.0)
            with Browsers(port, 3) as b:
                row(f"service{label} + scene, all at once (3 browsers, recording, retrain)", measure_(port, seconds),
                    port)
            httpx.post(f"http://127.0.0.1:{port}/api/recordings/{rec}/stop")
            httpx.delete(f"http://127.0.0.1:{port}/api/training/{job}")
    # The same first target and browsers with the kernel's own scheduler slice for the control path, beside the
    # default's short one (app/core/sched_slice.py)
    with service(viser=True, env={"EMBODY_CONTROL_SLICE_US": "0"}) as port:
        _wait_scene(port)
        time.sleep(2.0)
        with _first_target_load(port, "bench-slice"):
            for rate, tag in RATES.items():
                row(f"service --control-slice-us 0 + scene, 3 reading scene clients, recording, retrain{tag}",
                    _measure(port, seconds, rate), port)
        if have_browser:
            with Browsers(port, 1):
                row("service --control-slice-us 0 + scene, 1 headless browser", _measure(port, seconds), port)
            with Browsers(port, 1, reload_every=1.5) as b:
                result = _measure(port, seconds)
            row(f"service --control-slice-us 0 + scene, a browser reloading the scene every 1.5 s ({b.reloads} "
                "reloads)", result, port)
    pin_cpu = max(os.sched_getaffinity(0))
    with service(viser=True, env={"EMBODY_BUSY_POLL": "true", "EMBODY_CPU": str(pin_cpu)}) as port:
        _wait_scene(port)
        time.sleep(2.0)
        row(f"service --busy-poll --cpu {pin_cpu} + scene, no browser", _measure(port, seconds), port)
        if have_browser:
            with Browsers(port, 1):
                row(f"service --busy-poll --cpu {pin_cpu} + scene, 1 headless browser", _measure(port, seconds), port)
    if not have_browser:
        notes.append(f"- No browser rows: {CHROMIUM} is not installed.")
    load_end = os.getloadavg()
    targets = [f"- {who}: p99 {r['p99']:.2f} ms, {r['lost']} lost: "
               f"{'met' if r['p99'] <= BROWSER_P99_MS and r['lost'] == 0 else '**missed**'}"
               for who, r in browser_rows.items()]
    return "\n".join([
        "## Latency with the console in use (frame sent -> target received, loopback, 200 Hz unless a row says "
        "1 kHz)",
        "",
        f"Command: `python -m bench --only console_latency{' --quick' if quick else ''}` ({seconds:.0f} s per row). "
        "The scene runs in its own process (app/console/scene_process.py); the browsers render `/scene/` "
        "(the app's proxy) with software GL, on the same machine as the service, driven from a process of their "
        "own. The `--realtime` rows raise the measuring client (the operator's sender, the robot's reader) as the "
        "service's control path is raised, as `embody replay --realtime` would a source on this machine, except "
        "the one row that says otherwise. Scene: its own render rate and its lag behind the target, from "
        "`/api/health`.",
        f"Load average at the start: {load_start[0]:.2f} (1 min), {load_start[1]:.2f} (5 min); at the end: "
        f"{load_end[0]:.2f}; the whole run took {time.monotonic() - t_start:.0f} s. On a machine this loaded, the "
        "rows measure the machine as much as the service: they are the figures of one run, to be rerun when quiet.",
        "",
        "| run | frames | lost | p50 ms | p99 ms | max ms | run p50s ms | server p50 us | server p99 us | scene |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        *([""] + notes if notes else []),
        *(["", "Target: three scene clients, a recording on and a retrain running, the default mode (p99 <= 2 ms at "
               "200 Hz and <= 5 ms at 1 kHz, p50 <= the relay's + 0.3 ms, server-side latency_us p50 <= 150 us, no "
               "frame lost):", *(_judge_clients(rate, r, floor[rate]) for rate, r in clients.items())]
          if clients else []),
        *(["", f"Target: one headless Chromium rendering the scene, p99 <= {BROWSER_P99_MS:.0f} ms at 200 Hz, "
               "no frame lost:", *targets] if targets else []),
    ])
