"""`embody serve --demo`: a looping synthetic operator (profile 1 performing the actions) on `/ws/operator`.

It is an ordinary WebSocket client of the service, the same path an IMU bridge takes, so the demo exercises the
real pipeline. A real operator takes the robot over with `{"type": "hello", "takeover": true}`; the demo then
stops (it does not fight for the robot).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time

import websockets

from app.operator.demo import DemoOperator
from app.wire.messages import Hello, OperatorFrame

log = logging.getLogger("embody.demo")


async def run_demo_operator(url: str, token: str | None = None, rate_hz: float = 60.0) -> None:
    demo = DemoOperator(profile=1, seed=0, rate_hz=rate_hz)
    frames = demo.frames()
    headers = {"Authorization": f"Bearer {token}"} if token else None
    await asyncio.sleep(0.5)  # let the server finish starting
    try:
        async with websockets.connect(url + "?name=demo", additional_headers=headers) as ws:
            await ws.send(Hello(name="demo operator (profile 1)").to_json())
            period = 1.0 / rate_hz
            start = time.perf_counter()
            for seq, (_, angles) in enumerate(frames):
                deadline = start + seq * period
                delay = deadline - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                # Not validated here: the server answers a frame the contract refuses, as for any client.
                frame = OperatorFrame.model_construct(seq=seq, t=seq * period,
                                                      angles=[round(float(a), 4) for a in angles])
                await ws.send(frame.to_json())
                while True:  # read what the server said without blocking the stream
                    try:
                        reply = await asyncio.wait_for(ws.recv(), timeout=0)
                    except TimeoutError:
                        break
                    msg = json.loads(reply)
                    if msg.get("type") == "event" and "taken over" in (msg.get("detail") or ""):
                        log.info("demo operator taken over; stopping")
                        return
    except asyncio.CancelledError:
        raise
    except Exception as exc:
        log.info("demo operator stopped: %s", exc)
