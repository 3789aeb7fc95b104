"""`embody replay FILE` and `embody bridge xsens`: motion sources that drive the service's `/ws/operator`.

Arguments only (so `embody --help` stays quick); the handlers import their modules lazily.
"""

from __future__ import annotations

import argparse

from app.core.lazy import lazy as _lazy

DEFAULT_URL = "ws://127.0.0.1:8000/ws/operator"




def _connection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default=DEFAULT_URL, help=f"the service's operator socket (default {DEFAULT_URL})")
    p.add_argument("--token", default=None, help="API token, when the service is bound beyond loopback")
    p.add_argument("--takeover", action="store_true", help="take over from an operator who is driving now")
    p.add_argument("--realtime", action="store_true",
                   help="send at a raised scheduling priority (SCHED_FIFO, else nice -10; as `embody serve "
                        "--realtime`): for a source on the service's machine beside a browser or a retrain")


def register(subparsers: argparse._SubParsersAction) -> None:
    replay = subparsers.add_parser(
        "replay", help="stream a motion file (MCAP recording, CSV, Xsens MVNX, BVH) to the service",
        description="Stream a motion file to /ws/operator at its recorded timestamps. Exit status 0 when every "
                    "frame was sent and accepted, 1 otherwise (the summary says why), 2 for a bad file.")
    replay.add_argument("file", help="a .mcap recording, .csv, .mvnx or .bvh file (format found by content)")
    _connection_args(replay)
    replay.add_argument("--rate", type=float, default=1.0, help="playback speed (2.0: twice as fast)")
    replay.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    replay.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    replay.add_argument("--no-progress", action="store_true", help="no progress bar")
    replay.set_defaults(func=_lazy("app.sources.replay:cli_main"))

    bridge = subparsers.add_parser("bridge", help="live bridges from motion-capture systems to the service")
    kinds = bridge.add_subparsers(dest="bridge_command", metavar="SYSTEM", required=True)
    xsens = kinds.add_parser("xsens", help="Xsens MVN network streamer (UDP joint angles) -> /ws/operator")
    xsens.add_argument("--udp-port", type=int, default=9763, help="UDP port MVN streams to (default 9763)")
    xsens.add_argument("--bind", default="127.0.0.1",
                       help="address to listen on (0.0.0.0 to receive from another machine)")
    xsens.add_argument("--character", type=int, default=0, help="MVN character id to forward (default 0)")
    xsens.add_argument("--status-every", type=float, default=5.0, help="seconds between status lines")
    _connection_args(xsens)
    xsens.set_defaults(func=_lazy("app.sources.xsens_bridge:cli_main"))
