"""`embody replay FILE`: stream a motion file to `/ws/operator` at its recorded timestamps.

Scheduling is drift-free: frame i of loop k is due at `start + k * period + (t_i - t_0) / rate` on a monotonic
clock, so a late frame never delays the ones after it and an hour-long replay ends on time. Each wait sleeps in
asyncio until just before the deadline and yields for the last millisecond (`spin_s`), so a frame leaves at
its time and not when a long sleep happens to wake. A frame that is more
than `max_lag_s` late (the machine stalled, the socket was reconnecting) is skipped rather than sent in a burst:
a robot should not be driven by a backlog of stale poses.

The frame's `t` is the replay's own clock: seconds since the replay started, on the file's time axis scaled by
`rate` (monotonic across loops).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.core.errors import FormatError
from app.core.realtime import raise_priority
from app.sources.formats import read_motion_file
from app.sources.track import MotionTrack
from app.sources.ws_client import ClientStats, OperatorClient, OperatorConnectError, monotonic, summary_lines


@dataclass
class ReplaySummary:
    scheduled: int = 0  # frames whose time came
    sent: int = 0
    refused_locally: int = 0
    skipped_late: int = 0
    dropped_disconnected: int = 0
    server_errors: int = 0
    loops: int = 0
    duration_s: float = 0.0
    timing_errors_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (sent,) actual - scheduled
    stopped: str | None = None  # why the replay ended early

    def timing(self) -> tuple[float, float, float]:
        """(median, p99, max) absolute timing error in seconds (zeros when nothing was sent)."""
        e = np.abs(self.timing_errors_s)
        if e.size == 0:
            return 0.0, 0.0, 0.0
        return float(np.median(e)), float(np.percentile(e, 99)), float(e.max())

    def lines(self, stats: ClientStats | None = None) -> list[str]:
        med, p99, worst = self.timing()
        out = [f"frames sent: {self.sent} of {self.scheduled} in {self.duration_s:.2f} s"
               + (f" ({self.loops} loops)" if self.loops > 1 else ""),
               f"errors the server returned: {self.server_errors}",
               f"timing error vs the file's timestamps: median {med * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms, "
               f"max {worst * 1e3:.3f} ms"]
        if self.skipped_late:
            out.append(f"frames skipped for being late: {self.skipped_late}")
        if stats is not None:
            out += [line for line in summary_lines(stats) if not line.startswith(("frames sent", "errors from"))]
        if self.stopped:
            out.append(f"stopped early: {self.stopped}")
        return out


async def _wait_until(deadline: float, spin_s: float) -> None:
    delay = deadline - monotonic() - spin_s
    if delay > 0:
        await asyncio.sleep(delay)
    while monotonic() < deadline:
        await asyncio.sleep(0)


async def replay(track: MotionTrack, client: OperatorClient, *, rate: float = 1.0, loop: bool = False,
                 max_loops: int | None = None, max_lag_s: float = 0.25, spin_s: float = 0.001,
                 progress: object | None = None, stop: asyncio.Event | None = None) -> ReplaySummary:
    """Send `track` through `client` on its own timestamps; `progress` is a tqdm-like bar (update(n))."""
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    rel = (track.t - track.t[0]) / rate  # (N,) s after the start of a pass
    period = rel[-1] + 1.0 / (track.rate_hz * rate)  # one nominal step between the last and the first frame
    summary = ReplaySummary()
    errors: list[float] = []
    server_errors_before = client.stats.server_errors
    seq = 0
    start = monotonic() + 0.002
    k = 0
    while True:
        base = start + k * period
        for i in range(len(track)):
            if stop is not None and stop.is_set():
                summary.stopped = "interrupted"
                break
            if client.stats.taken_over:
                summary.stopped = "another operator took over"
                break
            due = base + rel[i]
            text = client.encode_frame(seq, float(k * period + rel[i]), track.angles[i])  # before the deadline
            await _wait_until(due, spin_s)
            summary.scheduled += 1
            if progress is not None:
                progress.update(1)  # type: ignore[attr-defined]
            if monotonic() - due > max_lag_s:
                summary.skipped_late += 1
                continue
            if text is not None and await client.send_text(text):
                errors.append(monotonic() - due)
                summary.sent += 1
            seq += 1
        k += 1
        if summary.stopped or not loop or (max_loops is not None and k >= max_loops):
            break
        if progress is not None and hasattr(progress, "reset"):
            progress.reset()
    summary.loops = k
    summary.duration_s = monotonic() - start
    summary.timing_errors_s = np.asarray(errors)
    summary.refused_locally = client.stats.refused_locally
    summary.dropped_disconnected = client.stats.dropped_disconnected
    await asyncio.sleep(0.05)  # let the server's answers to the last frames arrive
    summary.server_errors = client.stats.server_errors - server_errors_before
    return summary


async def _run(args: argparse.Namespace, track: MotionTrack) -> int:
    from tqdm import tqdm

    name = f"replay {Path(args.file).name}"
    client = OperatorClient(args.url, token=args.token, name=name, takeover=args.takeover)
    await client.connect()
    bar = tqdm(total=len(track), unit="frame", desc=Path(args.file).name, file=sys.stderr,
               disable=args.no_progress or None, dynamic_ncols=True)
    stop = asyncio.Event()  # Ctrl-C ends the replay (a --loop one included) with its summary
    loop = asyncio.get_running_loop()
    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGINT, stop.set)
    try:
        summary = await replay(track, client, rate=args.rate, loop=args.loop, progress=bar, stop=stop)
    finally:
        bar.close()
        await client.close()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.remove_signal_handler(signal.SIGINT)
    summary.server_errors = client.stats.server_errors
    for line in summary.lines(client.stats):
        print(line)
    failed = summary.server_errors or summary.refused_locally or summary.stopped not in (None, "interrupted")
    return 0 if summary.sent and not failed else 1


def cli_main(args: argparse.Namespace) -> int:
    """Handler of `embody replay` (argparse declared in app/sources/commands.py)."""
    if not args.rate > 0:
        print(f"embody replay: --rate must be positive, got {args.rate}", file=sys.stderr)
        return 2
    try:
        track = read_motion_file(args.file).from_time(args.start)
    except FormatError as exc:
        print(f"embody replay: {exc}", file=sys.stderr)
        return 2
    print(f"{track.source}: {track.duration:.2f} s" + (f" from {args.start:g} s on" if args.start else ""))
    for note in track.notes:
        print(f"note: {note}")
    if args.realtime:  # this thread runs the sending loop
        print(f"priority: {raise_priority().policy}")
    try:
        return asyncio.run(_run(args, track))
    except OperatorConnectError as exc:
        print(f"embody replay: {exc}", file=sys.stderr)
        return 1
