"""`embody serve`: FastAPI (REST + WebSockets, the scene proxied at `/scene/`) and the Viser scene's process."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser("serve", help="start the service and the console")
    serve.add_argument("--host", default=None, help="bind address (default 127.0.0.1; beyond loopback a token is "
                       "required)")
    serve.add_argument("--port", type=int, default=None, help="HTTP/WebSocket port (default 8000)")
    serve.add_argument("--viser-port", type=int, default=None, help="3D scene port (default 8080)")
    serve.add_argument("--model", default=None, help="bundle to activate (default models/default.safetensors)")
    serve.add_argument("--robot", default=None, help="robot description (default gen3)")
    serve.add_argument("--driver", default=None, help="the arm: sim (kinematic, default) or mujoco (physics: mass, "
                       "gravity, servos, contact); or EMBODY_DRIVER")
    serve.add_argument("--demo", action="store_true", default=None,
                       help="also start a looping synthetic operator (profile 1) on /ws/operator")
    serve.add_argument("--token", default=None, help="API token (or EMBODY_API_TOKEN)")
    serve.add_argument("--no-viser", action="store_true", help="no 3D scene (headless service)")
    serve.add_argument("--smoothing", choices=("none", "one_euro"), default=None,
                       help="filter jittery IMU input (default none)")
    serve.add_argument("--busy-poll", action="store_true", default=None,
                       help="keep the event loop spinning while an operator streams: lowest latency, one core "
                       "busy (or EMBODY_BUSY_POLL=true)")
    serve.add_argument("--cpu", type=int, default=None,
                       help="pin the event loop to this CPU, training on the others (Linux; with --busy-poll)")
    serve.add_argument("--realtime", action="store_true", default=None,
                       help="run the control path at real-time priority (SCHED_FIFO, else nice -10) where "
                       "permitted (or EMBODY_REALTIME=true; app/teleop/realtime.py)")
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    import logging
    import sys

    import uvicorn
    from pydantic import ValidationError

    from app.core.config import Settings
    from app.core.errors import EmbodyError
    from app.teleop.app import create_app

    overrides = {"host": args.host, "port": args.port, "viser_port": args.viser_port, "model": args.model,
                 "robot": args.robot, "driver": args.driver, "demo": args.demo, "api_token": args.token,
                 "smoothing": args.smoothing, "busy_poll": args.busy_poll, "cpu": args.cpu, "realtime": args.realtime}
    if args.no_viser:
        overrides["viser"] = False
    try:
        settings = Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        for err in exc.errors():
            print(f"embody serve: {err['msg'].removeprefix('Value error, ')}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        app = create_app(settings)
    except EmbodyError as exc:  # an unknown driver or robot, a driver that cannot drive that robot
        print(f"embody serve: {exc}", file=sys.stderr)
        return 2
    print(f"embody: console http://{settings.host}:{settings.port}  scene http://{settings.host}:{settings.port}"
          f"/scene/  docs http://{settings.host}:{settings.port}/docs", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                ws_max_size=1 << 20, ws_ping_interval=20, ws_ping_timeout=20,
                ws_per_message_deflate=settings.ws_compression)
    return 0
