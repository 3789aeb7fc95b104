"""`embody serve`'s arguments (the handler is app.serve): FastAPI (REST + WebSockets, the scene proxied at
`/scene/`) and the Viser scene's process."""

from __future__ import annotations

import argparse

from app.core.lazy import lazy


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser("serve", help="start the service and the console")
    serve.add_argument("--host", default=None, help="bind address (default 127.0.0.1; beyond loopback a token is "
                       "required)")
    serve.add_argument("--port", type=int, default=None, help="HTTP/WebSocket port (default 8000)")
    serve.add_argument("--viser-port", type=int, default=None, help="3D scene port (default 8080)")
    serve.add_argument("--model", default=None, help="bundle to activate (default models/default.safetensors)")
    serve.add_argument("--robot", default=None, help="robot description (default gen3)")
    serve.add_argument("--robot-visual", choices=("mesh", "primitive"), default=None,
                       help="draw the arm with Kinova's meshes (default) or primitive shapes")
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
    serve.set_defaults(func=lazy("app.serve:cli_main"))
