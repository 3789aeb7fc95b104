"""Soak: an operator streaming at 200 Hz for a long run while faults come on a schedule.

The service runs as `embody serve --no-viser` in its own process (so its memory and file descriptors are its own);
this process is the operator, one subscriber that watches every target, and the faults. Every cycle
(`cycle_s`), in order:

    0.05  subscribers join: readers, subscribers that never read, raw sockets that handshake and never read
    0.15  bad frames: wrong length, a string angle, an out-of-range angle, not JSON (each must be answered)
    0.25  the operator reconnects: its socket is aborted (no close handshake), it connects again
    0.30  a recording starts
    0.45  e-stop; 0.50 reset
    0.60  a second operator connection takes over (the first is closed by the service)
    0.70  the recording stops
    0.85  the subscribers vanish: readers close, the others are aborted

and every `retrain_every_s` a mapper retrain runs in its separate process; its bundle is activated, and rolled
back a few seconds later. The first retrain starts in the first cycle, so the warm sample has paid what only the
first one sets up (multiprocessing's resource tracker and its pipe); every later one starts after the warm sample,
so what a retrain leaves behind shows in the growth from warm to end. Give the run a retrain after the first cycle
(`retrain_every_s` < `duration_s`) for that growth to say anything about retraining. Before the operator's socket changes hands the stream pauses until the watcher has the
last target, so every frame sent is one the service accepted: a target it never published is lost.

Reported: targets lost (frames sent minus the targets the watcher received and the frames a target names as
superseded: a newer frame came in the same servo tick), bad frames answered, the p99 and p50
of frame-to-target latency per block (`block_s`), the service's memory (RSS, its web process and its servo
loop's together) and open file descriptors at the
start, after the first cycle (warm: everything has happened once) and at the end, and each recording checked:
complete MCAP, readable, and its targets' sequence numbers without a gap.

    python -m bench --only soak                  # 30 min in 5-minute blocks (--quick: 3 min, 30 s blocks)
    python -m bench.bench_soak --duration 90 --block 15 --cycle 15   # any length (tests/hardening: the CI one)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.core.realtime import raise_priority

ROOT = Path(__file__).resolve().parents[1]
NEUTRAL = [0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0]
#: Sequence numbers of bad frames: apart from the stream's, so a bad frame never hides a real one.
BAD_SEQ0 = 1_000_000_000
#: Targets: the soak's pass/fail lines.
MAX_P99_RATIO = 1.5
MAX_RSS_GROWTH_MB = 50.0


@dataclass
class SoakConfig:
    duration_s: float = 1800.0
    block_s: float = 300.0
    cycle_s: float = 60.0
    rate_hz: float = 200.0
    retrain_every_s: float = 600.0
    retrain_steps: int = 200
    readers: int = 4
    silent: int = 2  # subscribers that never read
    raw: int = 2  # sockets that complete the handshake and never read
    realtime: bool = False  # `embody serve --realtime`, and this process (the operator) raised the same way


@dataclass
class Sample:
    t: float
    rss_mb: float
    fds: int


@dataclass
class SoakResult:
    config: dict[str, Any]
    sent: int = 0
    received: int = 0
    lost: int = 0
    superseded: int = 0  # frames a newer one replaced in the same servo tick (mapped: only the newest)
    bad_sent: int = 0
    bad_answered: int = 0
    blocks: list[dict[str, float]] = field(default_factory=list)
    samples: dict[str, Sample] = field(default_factory=dict)
    recordings: list[dict[str, Any]] = field(default_factory=list)
    retrains: list[dict[str, Any]] = field(default_factory=list)
    events: dict[str, int] = field(default_factory=dict)
    subscribers_end: int = -1
    server_counters: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    load_avg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    load_samples: list[tuple[float, float]] = field(default_factory=list)  # (s from the start, 1-min load average)
    priority: dict[str, str] = field(default_factory=dict)  # the operator process's scheduling, with `realtime`
    wall_s: float = 0.0

    @property
    def rss_growth_mb(self) -> float:
        return self.samples["end"].rss_mb - self.samples["warm"].rss_mb

    @property
    def fd_growth(self) -> int:
        return self.samples["end"].fds - self.samples["warm"].fds

    @property
    def p99_ratio(self) -> float:
        p99 = [b["p99_ms"] for b in self.blocks]
        return max(p99) / p99[0] if p99 and p99[0] > 0 else float("nan")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _servo_child(pid: int) -> int | None:
    """The service's servo loop process (its child running app.servo.process), if it runs."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return None
    for child in children:
        try:
            if b"app.servo.process" in Path(f"/proc/{child}/cmdline").read_bytes():
                return int(child)
        except OSError:
            continue
    return None


def process_sample(pid: int, t: float) -> Sample:
    """The service's memory and descriptors: its web process and its servo loop's process together."""
    rss_kb, fds = 0, 0
    for proc in (pid, _servo_child(pid)):
        if proc is None:
            continue
        for line in Path(f"/proc/{proc}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss_kb += int(line.split()[1])
        fds += len(os.listdir(f"/proc/{proc}/fd"))
    return Sample(t, rss_kb / 1024.0, fds)


@contextlib.contextmanager
def serving(tmp: Path, realtime: bool = False):
    """`embody serve --no-viser` on a free port with its own models and recordings folders: (proc, port)."""
    port = _free_port()
    (tmp / "models").mkdir()
    (tmp / "models" / "default.safetensors").write_bytes((ROOT / "models" / "default.safetensors").read_bytes())
    (tmp / "recordings").mkdir()
    env = {**os.environ, "EMBODY_MODELS_DIR": str(tmp / "models"), "EMBODY_RECORDINGS_DIR": str(tmp / "recordings"),
           "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-viser", "--port", str(port),
                             "--log-level", "warning", *(["--realtime"] if realtime else [])], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=open(tmp / "server.log", "wb"))  # noqa: SIM115 - closed with the process
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited with {proc.returncode}: {(tmp / 'server.log').read_text()[-2000:]}")
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
                break
            if time.monotonic() > deadline:
                raise TimeoutError("server did not start")
            time.sleep(0.1)
        yield proc, port
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _angles(i: int, rate_hz: float) -> list[float]:
    t = i / rate_hz
    a = list(NEUTRAL)
    a[3] += 20 * np.sin(0.7 * t)
    a[5] += 25 * np.sin(0.5 * t)
    a[8] += 20 * np.sin(0.9 * t)
    return [round(float(x), 4) for x in a]


BAD_FRAMES = (
    lambda seq: json.dumps({"type": "frame", "seq": seq, "angles": NEUTRAL[:11]}),
    lambda seq: json.dumps({"type": "frame", "seq": seq, "angles": ["x", *NEUTRAL[1:]]}),
    lambda seq: json.dumps({"type": "frame", "seq": seq, "angles": [1000.0, *NEUTRAL[1:]]}),
    lambda seq: "{not json",
)


class Soak:
    def __init__(self, cfg: SoakConfig, port: int, pid: int, recordings_dir: Path) -> None:
        self.cfg = cfg
        self.http_url = f"http://127.0.0.1:{port}"
        self.ws_url = f"ws://127.0.0.1:{port}"
        self.port = port
        self.pid = pid
        self.recordings_dir = recordings_dir
        self.result = SoakResult(config=asdict(cfg))
        self.sent_at: dict[int, float] = {}
        self.recv_at: dict[int, float] = {}
        self.superseded: set[int] = set()  # seqs a target names as superseded in its servo tick
        self.seq = 0
        self.op: Any = None
        self.op_readers: list[asyncio.Task] = []
        self.paused = asyncio.Event()
        self.paused.set()  # set: streaming
        self.lock = asyncio.Lock()  # one change of the operator's socket at a time
        self.errors_seen: set[int] = set()
        self.nonjson_errors = 0
        self.t0 = 0.0

    def count(self, event: str) -> None:
        self.result.events[event] = self.result.events.get(event, 0) + 1

    # -- the operator -----------------------------------------------------------------------------------------
    async def _connect(self, takeover: bool) -> Any:
        import websockets

        deadline = time.monotonic() + 10
        while True:
            ws = await websockets.connect(f"{self.ws_url}/ws/operator", max_queue=None)
            await ws.send(json.dumps({"type": "hello", "name": "soak", "takeover": takeover}))
            try:
                while True:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
                    if msg.get("type") == "welcome":
                        self.op_readers.append(asyncio.create_task(self._read_operator(ws)))
                        return ws
                    if msg.get("type") == "error":
                        break
            except Exception:  # noqa: BLE001 - refused or no answer (the old socket not yet gone)
                pass
            await ws.close()
            if time.monotonic() > deadline:
                raise RuntimeError("the operator could not connect again within 10 s")
            await asyncio.sleep(0.05)

    async def _read_operator(self, ws: Any) -> None:
        with contextlib.suppress(Exception):
            async for raw in ws:
                msg = json.loads(raw)
                if msg.get("type") == "error":
                    seq = msg.get("seq")
                    if isinstance(seq, int) and seq >= BAD_SEQ0:
                        self.errors_seen.add(seq)
                    elif seq is None:
                        self.nonjson_errors += 1
                    else:
                        self.result.errors.append(f"frame {seq} refused: {msg.get('detail')}")

    async def _drain(self) -> None:
        """Wait (at most 2 s) until the watcher has the target of the last frame sent."""
        last = self.seq - 1
        deadline = time.monotonic() + 2.0
        while last >= 0 and last not in self.recv_at and time.monotonic() < deadline:
            await asyncio.sleep(0.005)

    async def stream(self, stop: asyncio.Event) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_t = time.perf_counter()
        while not stop.is_set():
            await self.paused.wait()
            now = time.perf_counter()
            if now < next_t:
                await asyncio.sleep(next_t - now)
            next_t = max(next_t + period, time.perf_counter() - period)  # no burst after a pause
            if not self.paused.is_set():
                continue
            seq = self.seq
            self.sent_at[seq] = time.perf_counter()
            try:
                await self.op.send(json.dumps({"type": "frame", "seq": seq, "t": seq * period,
                                               "angles": _angles(seq, self.cfg.rate_hz)}))
            except Exception as exc:  # noqa: BLE001 - a socket changing hands is paused, so this is a failure
                del self.sent_at[seq]
                self.result.errors.append(f"frame {seq} not sent: {type(exc).__name__}: {exc}")
                await asyncio.sleep(0.01)
                continue
            self.seq += 1

    async def reconnect(self) -> None:
        async with self.lock:
            self.paused.clear()
            await self._drain()
            self.op.transport.abort()  # a bridge that crashed: no close handshake
            self.op = await self._connect(takeover=False)
            self.paused.set()
        self.count("reconnect")

    async def takeover(self) -> None:
        async with self.lock:
            self.paused.clear()
            await self._drain()
            old = self.op
            self.op = await self._connect(takeover=True)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(old.wait_closed(), 5)
            if old.close_code != 4001:
                self.result.errors.append(f"the old operator was closed with {old.close_code}, not 4001")
            self.paused.set()
        self.count("takeover")

    async def bad_frames(self) -> None:
        for make in BAD_FRAMES:
            seq = BAD_SEQ0 + self.result.bad_sent
            await self.op.send(make(seq))
            self.result.bad_sent += 1
        self.count("bad_frames")

    # -- subscribers --------------------------------------------------------------------------------------------
    async def watch(self, ready: asyncio.Event) -> None:
        import websockets

        async with websockets.connect(f"{self.ws_url}/ws/robot", max_queue=None) as ws:
            ready.set()
            async for raw in ws:
                msg = json.loads(raw)
                if msg.get("type") == "target" and msg.get("seq", -1) >= 0:
                    self.recv_at.setdefault(msg["seq"], time.perf_counter())
                    self.superseded.update(msg.get("superseded") or ())

    async def join(self) -> list[Any]:
        import websockets

        crowd: list[Any] = []
        for _ in range(self.cfg.readers):
            ws = await websockets.connect(f"{self.ws_url}/ws/robot")
            crowd.append(("reader", ws, asyncio.create_task(self._drain_socket(ws))))
        for _ in range(self.cfg.silent):
            crowd.append(("silent", await websockets.connect(f"{self.ws_url}/ws/robot", max_queue=1), None))
        for _ in range(self.cfg.raw):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.setblocking(False)
            await asyncio.get_running_loop().sock_connect(s, ("127.0.0.1", self.port))
            s.sendall(b"GET /ws/robot HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
            crowd.append(("raw", s, None))
        self.count("subscribers_join")
        return crowd

    @staticmethod
    async def _drain_socket(ws: Any) -> None:
        with contextlib.suppress(Exception):
            async for _ in ws:
                pass

    async def vanish(self, crowd: list[Any]) -> None:
        for kind, handle, task in crowd:
            if kind == "reader":
                await handle.close()
                task.cancel()
            elif kind == "silent":
                handle.transport.abort()
            else:
                handle.close()
        self.count("subscribers_vanish")

    # -- REST faults ---------------------------------------------------------------------------------------------
    async def retrain(self, http: Any) -> None:
        t = time.perf_counter()
        active0 = (await http.get("/api/models/active")).json()["id"]
        r = await http.post("/api/training", json={"kind": "mapper", "steps": self.cfg.retrain_steps})
        if r.status_code != 202:
            self.result.errors.append(f"retrain not started: {r.status_code} {r.text[:200]}")
            return
        job_id = r.json()["id"]
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            job = (await http.get(f"/api/training/{job_id}")).json()
            if job["state"] in ("succeeded", "failed", "cancelled"):
                break
            await asyncio.sleep(0.5)
        else:
            self.result.errors.append(f"retrain {job_id} still running after 600 s")
            return
        if job["state"] != "succeeded":
            self.result.errors.append(f"retrain {job_id} {job['state']}: {job.get('error')}")
            return
        act = await http.post(f"/api/models/{job['bundle_id']}/activate")
        await asyncio.sleep(3.0)
        rb = await http.post("/api/models/rollback")
        active1 = (await http.get("/api/models/active")).json()["id"]
        ok = act.status_code == 200 and rb.status_code == 200 and active1 == active0
        if not ok:
            self.result.errors.append(f"retrain {job_id}: activate {act.status_code}, rollback {rb.status_code}, "
                                      f"active {active1} (was {active0})")
        self.result.retrains.append({"job": job_id, "bundle": job["bundle_id"], "start_s": round(t - self.t0, 1),
                                     "s": round(time.perf_counter() - t, 1), "activated_and_rolled_back": ok})
        self.count("retrain")

    async def cycle(self, http: Any, k: int) -> None:
        c = self.cfg.cycle_s
        start = self.t0 + k * c

        async def at(fraction: float) -> None:
            delay = start + fraction * c - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)

        self.result.load_samples.append((round(time.perf_counter() - self.t0, 1), os.getloadavg()[0]))
        await at(0.05)
        crowd = await self.join()
        await at(0.15)
        await self.bad_frames()
        await at(0.25)
        await self.reconnect()
        await at(0.30)
        r = await http.post("/api/recordings", json={"name": f"soak-{k}"})
        rec_id = r.json().get("id") if r.status_code == 201 else None
        if rec_id is None:
            self.result.errors.append(f"recording soak-{k} not started: {r.status_code} {r.text[:200]}")
        await at(0.45)
        await http.post("/api/robot/estop")
        await at(0.50)
        await http.post("/api/robot/reset")
        self.count("estop_reset")
        await at(0.60)
        await self.takeover()
        await at(0.70)
        if rec_id is not None:
            r = await http.post(f"/api/recordings/{rec_id}/stop")
            if r.status_code != 200:
                self.result.errors.append(f"recording {rec_id} not stopped: {r.status_code}")
            self.result.recordings.append({"id": rec_id})
            self.count("recording")
        await at(0.85)
        await self.vanish(crowd)

    async def run(self) -> SoakResult:
        import httpx

        cfg = self.cfg
        self.result.samples["start"] = process_sample(self.pid, 0.0)
        ready = asyncio.Event()
        watcher = asyncio.create_task(self.watch(ready))
        await asyncio.wait_for(ready.wait(), 10)
        self.op = await self._connect(takeover=False)
        stop = asyncio.Event()
        async with httpx.AsyncClient(base_url=self.http_url, timeout=60) as http:
            self.t0 = time.perf_counter()
            streamer = asyncio.create_task(self.stream(stop))
            retrains: list[asyncio.Task] = []
            n_cycles = max(1, int(cfg.duration_s // cfg.cycle_s))
            next_retrain = 0.02 * cfg.cycle_s
            for k in range(n_cycles):
                while next_retrain <= (k + 1) * cfg.cycle_s and next_retrain < cfg.duration_s:
                    retrains.append(asyncio.create_task(self._later(self.t0 + next_retrain, self.retrain(http))))
                    next_retrain += cfg.retrain_every_s
                await self.cycle(http, k)
                if k == 0:
                    await asyncio.sleep(max(0.0, self.t0 + cfg.cycle_s - time.perf_counter()))
                    self.result.samples["warm"] = process_sample(self.pid, time.perf_counter() - self.t0)
            await asyncio.sleep(max(0.0, self.t0 + n_cycles * cfg.cycle_s - time.perf_counter()))
            # A retrain still running keeps the stream going (bounded): its activation and rollback belong to
            # the soak.
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.gather(*retrains), 600)
            stop.set()
            await streamer
            await self._drain()
            await asyncio.sleep(0.5)
            await self.op.close()
            for task in self.op_readers:
                task.cancel()
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await watcher
            await asyncio.sleep(1.0)  # the service notices the closed sockets
            health = (await http.get("/api/health")).json()
            self.result.subscribers_end = health.get("subscribers", -1)
            self.result.server_counters = dict(health.get("counters", {}))
            self.result.samples["end"] = process_sample(self.pid, time.perf_counter() - self.t0)
        self.result.wall_s = time.perf_counter() - self.t0
        self._tally()
        self._check_recordings()
        self.result.load_avg = os.getloadavg()
        return self.result

    @staticmethod
    async def _later(when: float, coro: Any) -> None:
        await asyncio.sleep(max(0.0, when - time.perf_counter()))
        await coro

    def _tally(self) -> None:
        r = self.result
        r.sent = len(self.sent_at)
        r.received = sum(1 for s in self.sent_at if s in self.recv_at)
        r.superseded = sum(1 for s in self.sent_at if s in self.superseded and s not in self.recv_at)
        r.lost = r.sent - r.received - r.superseded
        r.bad_answered = len(self.errors_seen) + self.nonjson_errors
        seqs = np.array(sorted(self.sent_at))
        sent = np.array([self.sent_at[s] for s in seqs])
        got = np.array([self.recv_at.get(s, np.nan) for s in seqs])
        lat_ms = (got - sent) * 1000.0
        block = ((sent - self.t0) // self.cfg.block_s).astype(int)
        if len(block) and block.max() > 0:  # the last few frames (draining, a retrain finishing) join the block before
            last = block == block.max()
            if (sent[last][-1] - sent[last][0]) < self.cfg.block_s / 2:
                block[last] -= 1
        for b in range(int(block.max()) + 1 if len(block) else 0):
            v = lat_ms[(block == b) & np.isfinite(lat_ms)]
            if len(v):
                r.blocks.append({"block": b, "frames": int(len(v)), "p50_ms": float(np.percentile(v, 50)),
                                 "p99_ms": float(np.percentile(v, 99)), "max_ms": float(v.max())})

    def _check_recordings(self) -> None:
        from app.recording import topics
        from app.recording.store import is_complete, read_messages

        for rec in self.result.recordings:
            path = self.recordings_dir / f"{rec['id']}.mcap"
            seqs: list[int] = []
            skipped: set[int] = set()
            counts: dict[str, int] = {}
            try:
                for topic, _, msg in read_messages(path):
                    counts[topic] = counts.get(topic, 0) + 1
                    if topic == topics.ROBOT_TARGET and msg.get("seq", -1) >= 0:
                        seqs.append(msg["seq"])
                        skipped.update(msg.get("superseded") or ())
                readable = True
            except Exception as exc:  # noqa: BLE001 - reported, not raised
                readable = False
                self.result.errors.append(f"recording {rec['id']} unreadable: {exc}")
            # a gap: a frame between two recorded targets that no target mapped or superseded
            gaps = sum(1 for a, b in zip(seqs, seqs[1:], strict=False)
                       if any(s not in skipped for s in range(a + 1, b)) or b <= a)
            rec.update({"complete": is_complete(path), "readable": readable, "targets": len(seqs), "gaps": gaps,
                        "tf": counts.get(topics.TF, 0), "frames": counts.get(topics.OPERATOR_FRAME, 0)})


def soak(cfg: SoakConfig) -> SoakResult:
    with tempfile.TemporaryDirectory(prefix="embody-soak-") as tmp_name:
        tmp = Path(tmp_name)
        with serving(tmp, cfg.realtime) as (proc, port):
            priority = raise_priority().public() if cfg.realtime else {}
            result = asyncio.run(Soak(cfg, port, proc.pid, tmp / "recordings").run())
            result.priority = {k: str(v) for k, v in priority.items()}
            return result


def passed(r: SoakResult) -> dict[str, bool]:
    """The soak's targets, each True when met."""
    return {"no target lost": r.lost == 0 and r.sent > 0,
            "every bad frame answered": r.bad_answered == r.bad_sent > 0,
            f"p99 per block within {MAX_P99_RATIO}x of the first": r.p99_ratio <= MAX_P99_RATIO,
            f"memory growth < {MAX_RSS_GROWTH_MB:.0f} MB": r.rss_growth_mb < MAX_RSS_GROWTH_MB,
            "no file descriptor leak": r.fd_growth <= 0,
            "recordings complete, readable, no gap": bool(r.recordings) and all(
                x["complete"] and x["readable"] and x["gaps"] == 0 and x["targets"] > 0 for x in r.recordings),
            "retrains activated and rolled back": bool(r.retrains) and all(
                x["activated_and_rolled_back"] for x in r.retrains),
            "no subscriber left behind": r.subscribers_end == 0}


def report(r: SoakResult, command: str) -> str:
    cfg = r.config
    retrain_s = ", ".join(f"{x['s']:.0f} s from {x['start_s']:.0f} s" for x in r.retrains)
    lines = [
        "## Soak: 200 Hz operator under scheduled faults",
        "",
        f"`{command}`: {r.wall_s / 60:.1f} min of streaming at {cfg['rate_hz']:.0f} Hz, a fault cycle every "
        f"{cfg['cycle_s']:.0f} s (subscribers join and vanish, bad frames, reconnect, recording, e-stop and "
        f"reset, takeover), a retrain every {cfg['retrain_every_s']:.0f} s, the first in the first cycle "
        f"(activated, then rolled back). "
        f"Load average at the end {r.load_avg[0]:.2f} / {r.load_avg[1]:.2f} / {r.load_avg[2]:.2f} (1 / 5 / 15 min)."
        + (f" Service with `--realtime`; the operator process {r.priority.get('policy')} "
           f"{r.priority.get('value')}." if cfg.get("realtime") else ""),
        "",
        f"- targets lost: **{r.lost}** of {r.sent} frames sent ({r.sent / max(r.wall_s, 1e-9):.0f} frames/s; "
        f"{r.received} targets received by the watcher, {r.superseded} frames superseded in their servo tick); "
        f"bad frames answered {r.bad_answered} / {r.bad_sent}",
        "- events: " + ", ".join(f"{k} {v}" for k, v in sorted(r.events.items())),
        f"- service memory (RSS): start {r.samples['start'].rss_mb:.1f} MB, warm (after the first cycle) "
        f"{r.samples['warm'].rss_mb:.1f} MB, end {r.samples['end'].rss_mb:.1f} MB (growth from warm "
        f"{r.rss_growth_mb:+.1f} MB)",
        f"- open file descriptors: start {r.samples['start'].fds}, warm {r.samples['warm'].fds}, end "
        f"{r.samples['end'].fds}; subscribers at the end {r.subscribers_end}",
        f"- recordings: {len(r.recordings)}, complete {sum(x['complete'] for x in r.recordings)}, readable "
        f"{sum(x['readable'] for x in r.recordings)}, with a sequence gap {sum(x['gaps'] > 0 for x in r.recordings)}"
        f"; retrains {len(r.retrains)} ({retrain_s})",
        "",
        "| block | frames | p50 ms | p99 ms | max ms | p99 / first | load average (1 min) |",
        "|---|---|---|---|---|---|---|",
    ]
    first = r.blocks[0]["p99_ms"] if r.blocks else float("nan")
    for b in r.blocks:
        lo, hi = b["block"] * cfg["block_s"], (b["block"] + 1) * cfg["block_s"]
        loads = [v for t, v in r.load_samples if lo <= t < hi]
        load = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "-"
        lines.append(f"| {b['block']} ({lo / 60:.1f}-{hi / 60:.1f} min) | {b['frames']} | {b['p50_ms']:.2f} | "
                     f"{b['p99_ms']:.2f} | {b['max_ms']:.1f} | {b['p99_ms'] / first:.2f} | {load} |")
    lines += ["", "| target | met |", "|---|---|"]
    lines += [f"| {name} | {'yes' if ok else '**no**'} |" for name, ok in passed(r).items()]
    if r.errors:
        lines += ["", "Errors: " + "; ".join(r.errors[:10])]
    return "\n".join(lines)


def run(quick: bool = False) -> str:
    cfg = SoakConfig(duration_s=180, block_s=30, cycle_s=30, retrain_every_s=90) if quick else SoakConfig()
    cmd = "python -m bench --only soak" + (" --quick" if quick else "")
    return report(soak(cfg), cmd)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_soak", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1800.0)
    p.add_argument("--block", type=float, default=300.0)
    p.add_argument("--cycle", type=float, default=60.0)
    p.add_argument("--retrain-every", type=float, default=600.0)
    p.add_argument("--realtime", action="store_true",
                   help="serve with --realtime and raise this process (the operator) the same way")
    p.add_argument("--json", default=None, help="also write the raw result here")
    args = p.parse_args(argv)
    cfg = SoakConfig(duration_s=args.duration, block_s=args.block, cycle_s=args.cycle,
                     retrain_every_s=args.retrain_every, realtime=args.realtime)
    result = soak(cfg)
    print(report(result, "python -m bench.bench_soak " + " ".join(argv or sys.argv[1:])))
    if args.json:
        Path(args.json).write_text(json.dumps(asdict(result), indent=1, default=str))
    return 0 if all(passed(result).values()) else 1


if __name__ == "__main__":
    sys.exit(main())
