"""The scene's process: Viser, the 3D view and the panel, fed through a pipe by the web process.

`python -m app.console.scene_process --fd N --robot NAME --port P [--visual mesh|primitive]`
(`app/console/host.py` starts it; N: its end of a socket pair, read as a `multiprocessing` connection):
`main(conn, robot, port)` builds the `Console`, answers `Ready(port)`, then reads the pipe until `Stop` or until
the pipe closes (the web process went away), keeping only the latest of each kind of message in the
`SceneFeed`. Once a second it sends `SceneStats`. Clicks in the panel go back as `Command`s. Viser answers only
requests that carry the secret the web process passed (app/console/scene_secret.py).

The process runs at nice `SCENE_NICE`: on a machine whose cores it shares with the servo loop and the web
process, its bursts (serialising the whole scene for each browser that connects, rendering) wait for them.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from typing import Any

from app.console.protocol import (
    Command,
    Download,
    Notify,
    PanelState,
    Ready,
    SceneSnapshot,
    Stop,
    Trail,
    Workcell,
)
from app.console.scene import Console, SceneFeed
from app.console.scene_secret import SECRET_ENV, require_secret, take_secret
from app.robots.description import get_robot

log = logging.getLogger("embody.console")

STATS_PERIOD_S = 1.0
SCENE_NICE = 5  # added to the service's own nice value (training jobs: 10)


def main(conn: Any, robot: str, port: int, visual: str = "mesh") -> None:
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        os.nice(SCENE_NICE)
    except OSError:  # (a larger nice value is always permitted; kept so the scene never fails to start)
        pass
    lock = threading.Lock()

    def send(message: Any) -> None:
        with lock:
            try:
                conn.send(message)
            except (OSError, EOFError, BrokenPipeError):  # the service is gone; the reader ends the process
                pass

    def command(cmd: Command) -> None:
        send(cmd)

    secret = take_secret()
    if secret is None:  # never an open Viser port: the service always passes one
        raise SystemExit(f"the scene's process needs its secret in {SECRET_ENV}")
    require_secret(secret)
    feed = SceneFeed()
    console = Console(feed, port, get_robot(robot), send=command, visual=visual)
    send(Ready(console.port))
    stop = threading.Event()

    def report() -> None:
        while not stop.wait(STATS_PERIOD_S):
            send(console.stats())

    threading.Thread(target=report, daemon=True, name="console-stats").start()
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(message, SceneSnapshot):
                feed.snapshot = message
                feed.changed.set()
            elif isinstance(message, Trail):
                feed.trail = message.points
                feed.changed.set()
            elif isinstance(message, PanelState):
                feed.panel = message
                feed.changed.set()
            elif isinstance(message, Workcell):
                feed.workcell = message.scene
                feed.changed.set()
            elif isinstance(message, Notify):
                console.panel.notify(message)
            elif isinstance(message, Download):
                console.panel.download(message)
            elif isinstance(message, Stop):
                break
    finally:
        stop.set()
        t0 = time.perf_counter()
        console.stop()
        log.debug("scene stopped in %.2f s", time.perf_counter() - t0)


if __name__ == "__main__":
    from multiprocessing.connection import Connection

    parser = argparse.ArgumentParser(description="the console's scene (started by the service)")
    parser.add_argument("--fd", type=int, required=True, help="this end of the service's socket pair")
    parser.add_argument("--robot", default="gen3")
    parser.add_argument("--port", type=int, default=8080, help="Viser's port on 127.0.0.1 (0: a free one)")
    parser.add_argument("--visual", default="mesh", choices=("mesh", "primitive"))
    args = parser.parse_args()
    main(Connection(args.fd), args.robot, args.port, args.visual)
