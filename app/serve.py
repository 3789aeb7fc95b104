"""`embody serve`: build the settings from the arguments, then run the application under uvicorn."""

from __future__ import annotations

import argparse
import importlib.util
import logging
import socket
import sys

import uvicorn
from pydantic import ValidationError

from app.core.config import Settings
from app.core.errors import EmbodyError
from app.core.settings_args import overrides, validation_message
from app.main import create_app


def listen_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (`host`, `port`); port 0 picks a free one.

    The socket is made with `IPPROTO_TCP` named: asyncio sets TCP_NODELAY only on accepted sockets whose
    protocol number says TCP, and `socket.create_server` leaves it 0. Without TCP_NODELAY, Nagle's algorithm
    holds each small target behind the previous one's delayed acknowledgement (tens of milliseconds)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(2048)
    except OSError:
        sock.close()
        raise
    return sock


def cli_main(args: argparse.Namespace) -> int:
    try:
        settings = Settings(**overrides(args, Settings))
    except ValidationError as exc:
        print(f"embody serve: {validation_message(exc)}", file=sys.stderr)
        return 2
    if settings.event_loop == "uvloop" and importlib.util.find_spec("uvloop") is None:
        print("embody serve: --event-loop uvloop: uvloop is not installed (pip install uvloop)", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # httpx logs every request at INFO: the scene's relay (app/api/routes/scene_proxy.py) fetches the scene's
    # page from Viser's own port for each browser, and that line is not a request the user made.
    logging.getLogger("httpx").setLevel(max(logging.WARNING, logging.getLogger().level))
    # Bound here, before the app exists: `--port 0` becomes a free port that the app (the demo operator's URL)
    # and the line below report, and a port in use is one clear error.
    try:
        sock = listen_socket(settings.host, settings.port)
    except OSError as exc:
        print(f"embody serve: cannot listen on {settings.host}:{settings.port}: {exc.strerror}", file=sys.stderr)
        return 2
    settings = settings.model_copy(update={"port": sock.getsockname()[1]})
    try:
        app = create_app(settings)
    except EmbodyError as exc:  # an unknown driver or robot, a driver that cannot drive that robot
        sock.close()
        print(f"embody serve: {exc}", file=sys.stderr)
        return 2
    print(f"embody: console http://{settings.host}:{settings.port}  scene http://{settings.host}:{settings.port}"
          f"/scene/  docs http://{settings.host}:{settings.port}/docs", flush=True)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=args.log_level,
                            loop=settings.event_loop,
                            ws="websockets-sansio", ws_max_size=1 << 20, ws_ping_interval=20, ws_ping_timeout=20,
                            ws_per_message_deflate=settings.ws_compression)
    uvicorn.Server(config).run(sockets=[sock])
    return 0
