"""The `embody` command. Each area registers its own subcommands in its `commands` module:

    embody dataset robot|operator     app/learning/commands.py
    embody train vae|mapper|baseline  app/learning/commands.py
    embody evaluate                   app/learning/commands.py
    embody serve                      app/commands.py
    embody replay, embody bridge      app/sources/commands.py
    embody experiment reach           app/experiment/commands.py
    embody robot ...                  app/robots/commands.py
    embody export lerobot             app/recording/commands.py

A `commands` module defines `register(subparsers)`, which adds parsers whose `func(args) -> int` does the
work through `app.core.lazy.lazy`, so `embody --help` imports no torch, pinocchio or FastAPI.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from app import __version__

COMMAND_MODULES = (
    "app.robots.commands",
    "app.learning.commands",
    "app.commands",
    "app.sources.commands",
    "app.experiment.commands",
    "app.recording.commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="embody", description=__doc__.splitlines()[0].strip(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"embody {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):  # that area is not built yet
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
