"""Motion sources: the Xsens bridge's added latency and the replay's timing accuracy.

- Bridge: MXTP20 datagrams sent over loopback UDP at MVN's 240 Hz to `XsensBridge`, forwarded to a WebSocket
  sink. Added latency = from the datagram that completed a sample reaching the bridge's protocol callback to
  its frame having been handed to the socket (`XsensBridge.stats`). Side by side: one datagram per sample vs
  samples split over two datagrams, and the parser and frame-encoding costs alone.
- Replay: a 120 Hz track with uneven steps replayed to the sink; error = actual send time - the file's
  timestamp on the replay's clock (and the sink's arrival spacing against the file's), with the default
  1 ms spin before each deadline vs plain asyncio.sleep.

    python -m bench --only sources [--quick]
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import time

import numpy as np

from app.sources.replay import replay
from app.sources.track import MotionTrack
from app.sources.ws_client import OperatorClient
from app.sources.xsens_bridge import XsensBridge
from app.sources.xsens_protocol import SampleAssembler, build_datagram, right_arm_items
from app.wire.messages import OperatorFrame


def _sink_main(conn) -> None:
    """A /ws/operator stand-in (its own process, so it takes no GIL from what is measured): welcomes, records
    (arrival perf_counter, seq) and sends them back when told to stop. perf_counter is CLOCK_MONOTONIC, one
    clock for every process on the machine."""
    from websockets.asyncio.server import serve

    arrivals: list[tuple[float, int]] = []

    async def handler(ws) -> None:
        await ws.send(json.dumps({"type": "welcome", "active": True}))
        async for raw in ws:
            now = time.perf_counter()
            msg = json.loads(raw)
            if msg.get("type") == "frame":
                arrivals.append((now, msg["seq"]))
            elif msg.get("type") == "hello":
                await ws.send(json.dumps({"type": "welcome", "active": True}))

    async def main() -> None:
        async with serve(handler, "127.0.0.1", 0, compression=None) as server:
            conn.send(server.sockets[0].getsockname()[1])
            await asyncio.get_running_loop().run_in_executor(None, conn.recv)
        conn.send(arrivals)

    asyncio.run(main())


class Sink:
    def __init__(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_sink_main, args=(child,), daemon=True)
        self.arrivals: list[tuple[float, int]] = []

    def __enter__(self) -> Sink:
        self._proc.start()
        self.port = self._conn.recv()
        return self

    def __exit__(self, *exc: object) -> None:
        self._conn.send("stop")
        self.arrivals = self._conn.recv()
        self._proc.join(5)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/operator"


def _ms(a) -> str:
    return f"{a * 1e3:.3f}"


def _stats(x: np.ndarray) -> tuple[float, float, float]:
    x = np.abs(np.asarray(x))
    return float(np.median(x)), float(np.percentile(x, 99)), float(x.max())


def _datagrams(n: int, split: bool, rng: np.random.Generator) -> list[list[bytes]]:
    out = []
    filler = [(256 * s, 256 * (s + 1), 1.0, 2.0, 3.0) for s in (1, 2, 3, 4)]  # spine joints MVN also sends
    for k in range(n):
        items = filler + right_arm_items(rng.uniform(-30, 30, 12))
        if split:
            out.append([build_datagram(k, items[:4], time_code_ms=k * 4, datagram_index=0, last=False),
                        build_datagram(k, items[4:], time_code_ms=k * 4, datagram_index=1, last=True)])
        else:
            out.append([build_datagram(k, items, time_code_ms=k * 4)])
    return out


def _send_paced(port: int, samples: list[list[bytes]], rate_hz: float) -> None:
    """The MVN stand-in; run in its own process."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.perf_counter()
        for k, parts in enumerate(samples):
            delay = start + k / rate_hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            for d in parts:
                s.sendto(d, ("127.0.0.1", port))


def _send_in_process(port: int, samples: list[list[bytes]], rate_hz: float) -> None:
    import multiprocessing as mp

    proc = mp.get_context("spawn").Process(target=_send_paced, args=(port, samples, rate_hz), daemon=True)
    proc.start()
    proc.join()


async def _bridge_run(url: str, samples: list[list[bytes]], rate_hz: float) -> XsensBridge:
    async with OperatorClient(url, name="bench bridge") as client:
        bridge = XsensBridge(client, udp_port=0)
        await bridge.start()
        await asyncio.to_thread(_send_in_process, bridge.port, samples, rate_hz)
        await asyncio.sleep(0.2)
        await bridge.stop()
    return bridge


def _bridge_section(quick: bool) -> list[str]:
    n = 500 if quick else 3000
    rng = np.random.default_rng(0)
    rows = []
    for split in (False, True, False, True)[: 2 if quick else 4]:
        with Sink() as sink:
            bridge = asyncio.run(_bridge_run(sink.url, _datagrams(n, split, rng), 240.0))
        lat = np.asarray(bridge.stats.latencies_s)
        med, p99, worst = _stats(lat)
        c = bridge.assembler.counters
        rows.append(f"| {'2 datagrams' if split else '1 datagram'} per sample | {c.datagrams} | "
                    f"{bridge.stats.frames_sent} | {_ms(med)} | {_ms(p99)} | {_ms(worst)} | "
                    f"{bridge.stats.superseded} |")
    # The pure costs inside that latency.
    parts = _datagrams(2000, False, rng)
    asm = SampleAssembler()
    t0 = time.perf_counter()
    for p in parts:
        asm.feed(p[0])
    parse_us = (time.perf_counter() - t0) / len(parts) * 1e6
    angles = rng.uniform(-30, 30, (2000, 12))
    t0 = time.perf_counter()
    for k, a in enumerate(angles):
        OperatorFrame(seq=k, t=k / 240, angles=[float(v) for v in a]).model_dump_json()
    encode_us = (time.perf_counter() - t0) / len(angles) * 1e6
    return [
        "### Xsens bridge: added latency, datagram received -> frame sent",
        "",
        f"{n} samples per run at 240 Hz over loopback UDP, 8 joints per sample (4 spine joints, then the 4 "
        "right-arm ones), forwarded to a WebSocket sink; the UDP sender and the sink are separate processes.",
        "",
        "| samples | datagrams | frames sent | median ms | p99 ms | max ms | superseded |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Inside that: parsing + reassembly {parse_us:.1f} us per datagram, OperatorFrame validation + JSON "
        f"{encode_us:.1f} us per frame.",
    ]


def _track(n: int) -> MotionTrack:
    t = np.arange(n) / 120.0
    t = t + np.where(np.arange(n) % 4 == 0, 0.002, 0.0)  # uneven steps: follow the file, not a nominal rate
    k = np.arange(n)[:, None]
    return MotionTrack(t, 10 * np.sin(0.05 * k + np.arange(12)), 120.0, "bench track")


async def _replay_run(url: str, track: MotionTrack, spin_s: float):
    async with OperatorClient(url) as client:
        return await replay(track, client, spin_s=spin_s)


def _replay_section(quick: bool) -> list[str]:
    n = 600 if quick else 2400
    track = _track(n)
    rows = []
    reps = 1 if quick else 2
    for spin in (0.001, 0.0) * reps:  # interleaved: A B A B, so a burst of load hits both
        with Sink() as sink:
            summary = asyncio.run(_replay_run(sink.url, track, spin))
        arrivals = {seq: t for t, seq in sink.arrivals}
        med, p99, worst = summary.timing()
        seqs = np.array(sorted(arrivals))
        arr = np.array([arrivals[s] for s in seqs])
        file_t = track.t[seqs] - track.t[seqs[0]]
        offset = (arr - arr[0]) - file_t  # arrival vs file time, first frame aligned
        dmed, dp99, _ = _stats(offset - np.median(offset))
        tenth = max(1, len(offset) // 10)  # drift: the last tenth's median offset minus the first tenth's
        drift = float(np.median(offset[-tenth:]) - np.median(offset[:tenth]))
        rows.append(f"| {'1 ms spin (default)' if spin else 'asyncio.sleep only'} | {summary.sent} | "
                    f"{_ms(med)} | {_ms(p99)} | {_ms(worst)} | {_ms(dmed)} | {_ms(dp99)} | {_ms(drift)} |")
    return [
        "### Replay: timing accuracy against the file's timestamps",
        "",
        f"{n} frames of a 120 Hz track with uneven steps ({track.duration:.1f} s), {reps} run(s) of each "
        "variant interleaved, replayed at rate 1 to a "
        "WebSocket sink in another process. Send error: actual send time - scheduled time (replay's own clock). Arrival: the "
        "sink's receive times against the file's timestamps, first frame aligned, median offset removed; "
        "drift: the median offset of the last tenth of the frames minus that of the first tenth (a clock that "
        "accumulated error would show it here). The arrival columns also carry the sink process's own delays: "
        "when the loaded machine starves it, its backlog shows as arrival error and drift while the send "
        "columns stay on time. Frames short of the total were skipped for being more than 0.25 s late.",
        "",
        "| waiting | frames | send median ms | send p99 ms | send max ms | arrival median ms | arrival p99 ms "
        "| drift ms |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]


def run(quick: bool) -> str:
    load = os.getloadavg()
    body = [*_bridge_section(quick), "", *_replay_section(quick)]
    end = os.getloadavg()
    lines = [
        "## Motion sources",
        "",
        "`python -m bench --only sources` (bench/bench_sources.py). Loopback only. The machine (2 cores) is "
        f"shared with other work: load average {load[0]:.2f} at the start, {end[0]:.2f} at the end, so the "
        "tails (p99, max) show that load's stalls; the medians are the sources' own cost.",
        "",
        *body,
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    print(run(quick=True))
