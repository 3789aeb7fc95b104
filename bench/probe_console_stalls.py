"""Where the console's stalls come from: one served configuration, several windows of a 200 Hz stream.

`python -m bench.probe_console_stalls [--seconds 4]`. Against `embody serve` (scene on) and `--no-viser`, it
streams 200 frames/s and reports, per window, the end-to-end p50 / p99 / max (ms), the server's latency_us
p99 / max and the largest gap between two targets received: the scene with no client; three scene WebSocket
clients that only read; a scene client connecting (and receiving the whole scene) every 0.5 s. The scene
clients speak Viser's protocol (subprotocol `viser-v<version>`), as a browser does, without rendering.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import time

import httpx
import numpy as np
import websockets

from bench.bench_latency import _angles, service


def _scene_url(port: int, timeout: float = 90.0) -> str:
    deadline = time.monotonic() + timeout
    health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=10).json()
    while not (health.get("scene_path") or health.get("viser_port")) and time.monotonic() < deadline:
        time.sleep(0.2)  # the scene's process is starting
        health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=10).json()
    proxied = health.get("scene_path")
    if proxied:  # the scene served through the app's own port
        return f"ws://127.0.0.1:{port}{proxied.rstrip('/')}"
    return f"ws://127.0.0.1:{health['viser_port']}"


def _subprotocol() -> str:
    import viser

    return f"viser-v{viser.__version__}"


async def _reader(url: str, stop: asyncio.Event, counts: list[int]) -> None:
    async with websockets.connect(url, subprotocols=[_subprotocol()], max_size=None, compression=None) as ws:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                msg = await asyncio.wait_for(ws.recv(), 0.2)
                counts[0] += len(msg)


async def _reconnector(url: str, stop: asyncio.Event, counts: list[int], windows: list[tuple[float, float]]) -> None:
    while not stop.is_set():
        t0 = time.perf_counter()
        async with websockets.connect(url, subprotocols=[_subprotocol()], max_size=None, compression=None) as ws:
            end = time.perf_counter() + 0.3
            while time.perf_counter() < end:
                with contextlib.suppress(TimeoutError):
                    counts[0] += len(await asyncio.wait_for(ws.recv(), max(0.01, end - time.perf_counter())))
        windows.append((t0, time.perf_counter()))
        await asyncio.sleep(0.2)


async def window(port: int, seconds: float, scene: str | None, extra: str) -> dict:
    """Stream at 200 Hz for `seconds` while `extra` ("none", "readers", "reconnect") runs against `scene`."""
    n = int(200 * seconds)
    sent = np.zeros(n)
    got = np.full(n, np.nan)
    srv = np.full(n, np.nan)
    stop = asyncio.Event()
    counts = [0]
    windows: list[tuple[float, float]] = []
    side = []
    if extra == "readers" and scene:
        side = [asyncio.create_task(_reader(scene, stop, counts)) for _ in range(3)]
    elif extra == "reconnect" and scene:
        side = [asyncio.create_task(_reconnector(scene, stop, counts, windows))]
    await asyncio.sleep(1.0)
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.3)

        async def receive() -> None:
            async for text in robot:
                t = time.perf_counter()
                msg = json.loads(text)
                seq = msg.get("seq")
                if msg.get("type") == "target" and isinstance(seq, int) and 0 <= seq < n:
                    got[seq], srv[seq] = t, msg.get("latency_us", np.nan)

        async def drain() -> None:
            async for _ in op:
                pass

        tasks = [asyncio.create_task(receive()), asyncio.create_task(drain())]
        start = time.perf_counter() + 0.05
        for i in range(n):
            delay = start + i / 200 - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent[i] = time.perf_counter()
            await op.send(json.dumps({"type": "frame", "seq": i, "angles": _angles(i, 200)}))
        await asyncio.sleep(0.5)
        for t in tasks:
            t.cancel()
    stop.set()
    for t in side:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(t, 2)
    lat = (got - sent) * 1e3
    ok = ~np.isnan(lat)
    gaps = np.diff(got[ok]) * 1e3
    return {"lost": int((~ok).sum()), "p50": float(np.median(lat[ok])), "p99": float(np.percentile(lat[ok], 99)),
            "max": float(lat[ok].max()), "srv_p99": float(np.nanpercentile(srv, 99)),
            "srv_max": float(np.nanmax(srv)), "gap_max": float(gaps.max()), "scene_mb": counts[0] / 1e6,
            "connects": len(windows)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    args = parser.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("| configuration | lost | p50 ms | p99 ms | max ms | server p99 us | server max us | max gap ms | "
          "scene MB read |")
    print("|---|---|---|---|---|---|---|---|---|")
    with service() as bare:
        r = asyncio.run(window(bare, args.seconds, None, "none"))
        print(f"| --no-viser | {r['lost']} | {r['p50']:.3f} | {r['p99']:.3f} | {r['max']:.2f} | {r['srv_p99']:.0f} "
              f"| {r['srv_max']:.0f} | {r['gap_max']:.2f} | - |")
    with service(viser=True) as port:
        url = _scene_url(port)
        for extra, label in (("none", "scene, no client"), ("readers", "scene, 3 reading clients"),
                             ("reconnect", "scene, a client connecting every 0.5 s")):
            r = asyncio.run(window(port, args.seconds, url, extra))
            print(f"| {label} | {r['lost']} | {r['p50']:.3f} | {r['p99']:.3f} | {r['max']:.2f} | {r['srv_p99']:.0f} "
                  f"| {r['srv_max']:.0f} | {r['gap_max']:.2f} | {r['scene_mb']:.1f} ({r['connects']} connects) |")
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.2f}")


if __name__ == "__main__":
    main()
