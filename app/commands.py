"""`embody serve`'s arguments (the handler is app.serve): FastAPI (REST + WebSockets, the scene proxied at
`/scene/`) and the Viser scene's process."""

from __future__ import annotations

import argparse

from app.core.config import FLAG_ALIASES, Settings
from app.core.lazy import lazy
from app.core.settings_args import add_settings_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser("serve", help="start the service and the console",
                                  description="Every flag is a setting of app/core/config.py (also read from "
                                  "the environment as EMBODY_<NAME>); a flag given wins.")
    add_settings_arguments(serve, Settings, aliases=FLAG_ALIASES)
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(func=lazy("app.serve:cli_main"))
