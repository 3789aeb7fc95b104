"""Helpers for service tests: frames, socket clients, a second valid bundle."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np

#: A comfortable pose: arm forward, elbow bent, every angle well inside the plausible ranges.
NEUTRAL = [0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0]


def frame(seq: int, angles: list[float] | None = None, **extra: Any) -> str:
    return json.dumps({"type": "frame", "seq": seq, "angles": list(angles or NEUTRAL), **extra})


def wave(seq: int, rate_hz: float = 100.0) -> list[float]:
    """A smooth arm motion for streaming tests."""
    t = seq / rate_hz
    a = list(NEUTRAL)
    a[3] += 20 * np.sin(0.7 * t)
    a[5] += 25 * np.sin(0.5 * t)
    a[8] += 20 * np.sin(0.9 * t)
    return [float(x) for x in a]


async def recv_json(ws: Any, timeout: float = 2.0) -> dict[str, Any]:
    return json.loads(await asyncio.wait_for(ws.recv(), timeout))


async def recv_until(ws: Any, predicate: Any, timeout: float = 3.0) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        remaining = deadline - loop.time()
        if remaining <= 0:
            raise TimeoutError("expected message did not arrive")
        msg = await recv_json(ws, remaining)
        if predicate(msg):
            return msg


def perturbed_bundle(source: Path, dest: Path, scale: float = 0.05, seed: int = 1) -> str:
    """A second valid bundle: the shipped one with its mapper weights perturbed (a different model id)."""
    import torch

    from app.learning.bundle import load_bundle, save_bundle

    bundle = load_bundle(source)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in bundle.mapper.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))
    bundle.metadata = {**bundle.metadata, "parent": bundle.id}
    bundle.metadata.pop("id", None)
    save_bundle(bundle, dest)
    return load_bundle(dest).id


def covered(targets: list[dict[str, Any]]) -> list[int]:
    """The frames a stream of targets accounts for, in order: each target's own seq and those it superseded
    (frames that arrived in the same servo tick before it: only the newest of a tick is mapped)."""
    out: list[int] = []
    for t in targets:
        out.extend(t.get("superseded") or ())
        out.append(t["seq"])
    return out


async def send_paced(op: Any, frames: list[str], rate_hz: float) -> None:
    """Send `frames` at `rate_hz`, on an absolute schedule (a sensor's own rate)."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    for k, text in enumerate(frames):
        delay = t0 + k / rate_hz - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        await op.send(text)
