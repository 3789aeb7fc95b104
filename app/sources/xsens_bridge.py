"""`embody bridge xsens`: Xsens MVN network-streamer UDP datagrams in, operator frames out on `/ws/operator`.

Configure MVN's Network Streamer to send "Joint Angles" (message type 20) by UDP to this machine's port (9763 by
default). Each complete sample of the chosen character becomes one OperatorFrame (seq: the bridge's own counter;
t: the sample's time code in seconds); everything else that arrives is counted (app.sources.xsens_protocol).

Real-time semantics: when samples arrive faster than the socket takes them, the newest wins (older ones are
counted as superseded, never queued), so a slow link adds no growing delay. The latency from the datagram that
completed a sample to its frame having been handed to the socket is recorded for every frame (`stats`).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from app.core.realtime import raise_priority
from app.sources.ws_client import OperatorClient, OperatorConnectError, monotonic, summary_lines
from app.sources.xsens_protocol import SampleAssembler


@dataclass
class BridgeStats:
    frames_sent: int = 0
    frames_not_sent: int = 0  # refused by the frame contract, or the socket was down
    missing_right_arm: int = 0  # complete samples without all four right-arm joints
    superseded: int = 0  # samples replaced by a newer one before they could be sent
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))

    def latency(self) -> tuple[float, float]:
        """(median, p99) seconds from datagram received to frame sent."""
        if not self.latencies_s:
            return 0.0, 0.0
        a = np.asarray(self.latencies_s)
        return float(np.median(a)), float(np.percentile(a, 99))


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, bridge: XsensBridge) -> None:
        self.bridge = bridge

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.bridge._on_datagram(data, monotonic())


class XsensBridge:
    """Receives MVN joint-angle datagrams on a UDP port and forwards the right arm through `client`."""

    def __init__(self, client: OperatorClient, *, udp_port: int = 9763, bind: str = "127.0.0.1",
                 character_id: int = 0) -> None:
        self.client = client
        self.udp_port = udp_port
        self.bind = bind
        self.assembler = SampleAssembler(character_id)
        self.stats = BridgeStats()
        self.port: int | None = None  # the bound port (useful with udp_port=0)
        self._transport: asyncio.DatagramTransport | None = None
        self._latest: tuple[float, float, np.ndarray] | None = None  # (received, t, angles)
        self._ready = asyncio.Event()
        self._sender: asyncio.Task[None] | None = None
        self._seq = 0

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self),
                                                           local_addr=(self.bind, self.udp_port))
        self._transport = transport  # type: ignore[assignment]
        self.port = transport.get_extra_info("sockname")[1]
        self._sender = asyncio.create_task(self._send_loop(), name="xsens-bridge-sender")

    async def stop(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._sender is not None:
            self._sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sender
            self._sender = None

    def _on_datagram(self, data: bytes, received: float) -> None:
        sample = self.assembler.feed(data)
        if sample is None:
            return
        angles = sample.right_arm()
        if angles is None:
            self.stats.missing_right_arm += 1
            return
        if self._latest is not None:
            self.stats.superseded += 1
        self._latest = (received, sample.time_code_ms / 1000.0, angles)
        self._ready.set()

    async def _send_loop(self) -> None:
        while True:
            await self._ready.wait()
            self._ready.clear()
            item, self._latest = self._latest, None
            if item is None:
                continue
            received, t, angles = item
            ok = await self.client.send_frame(self._seq, t, angles)
            self._seq += 1
            if ok:
                self.stats.latencies_s.append(monotonic() - received)
                self.stats.frames_sent += 1
            else:
                self.stats.frames_not_sent += 1

    def summary_lines(self) -> list[str]:
        c = self.assembler.counters
        med, p99 = self.stats.latency()
        out = [f"datagrams: {c.datagrams}, joint-angle samples: {c.samples}, frames sent: {self.stats.frames_sent}",
               f"ignored: {c.other_types} other message types, {c.other_characters} other characters, "
               f"{c.truncated} truncated, {c.malformed} malformed, {c.incomplete_samples} incomplete samples, "
               f"{self.stats.missing_right_arm} without the right arm",
               f"added latency datagram -> frame sent: median {med * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms"]
        return out + [line for line in summary_lines(self.client.stats) if not line.startswith("frames sent")]


async def _run(args: argparse.Namespace) -> int:
    client = OperatorClient(args.url, token=args.token, name="xsens bridge", takeover=args.takeover)
    await client.connect()
    bridge = XsensBridge(client, udp_port=args.udp_port, bind=args.bind, character_id=args.character)
    try:
        await bridge.start()
    except OSError as exc:
        await client.close()
        print(f"embody bridge xsens: cannot listen on udp {args.bind}:{args.udp_port}: {exc}", file=sys.stderr)
        return 1
    print(f"listening for MVN joint angles (MXTP20) on udp {args.bind}:{bridge.port}, character "
          f"{args.character}; forwarding to {args.url} (Ctrl-C to stop)", flush=True)
    try:
        last = -1
        while not client.stats.taken_over:
            await asyncio.sleep(args.status_every)
            if bridge.stats.frames_sent != last:
                last = bridge.stats.frames_sent
                print(" | ".join(bridge.summary_lines()[:1]), flush=True)
    finally:
        await bridge.stop()
        await client.close()
        for line in bridge.summary_lines():
            print(line, flush=True)
    return 1 if client.stats.taken_over else 0


def cli_main(args: argparse.Namespace) -> int:
    """Handler of `embody bridge xsens` (argparse declared in app/sources/commands.py)."""
    if args.realtime:  # this thread runs the sending loop
        print(f"priority: {raise_priority().policy}")
    try:
        return asyncio.run(_run(args))
    except OperatorConnectError as exc:
        print(f"embody bridge xsens: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
