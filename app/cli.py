"""The `embody` command. Each area registers its own subcommands in its `commands` module:

    embody dataset robot|operator     app/learning/commands.py
    embody train vae|mapper|baseline  app/learning/commands.py
    embody evaluate                   app/learning/commands.py
    embody serve                      app/commands.py
    embody replay, embody bridge      app/sources/commands.py
    embody experiment reach           app/experiment/commands.py
    embody robot ...                  app/robots/commands.py
    embody export lerobot|ros2bag     app/recording/commands.py

A `commands` module defines `register(subparsers)`, which adds parsers whose `func(args) -> int` does the
work through `app.core.lazy.lazy`, so `embody --help` imports no torch, pinocchio or FastAPI.
"""

from __future__ import annotations

import argparse
import sys

from app import __version__
from app import commands as serve_commands
from app.core.errors import EmbodyError
from app.experiment import commands as experiment_commands
from app.learning import commands as learning_commands
from app.recording import commands as recording_commands
from app.robots import commands as robot_commands
from app.sources import commands as source_commands

COMMAND_MODULES = (robot_commands, learning_commands, serve_commands, source_commands, experiment_commands,
                   recording_commands)


class Parser(argparse.ArgumentParser):
    """Every parser of `embody`: a usage mistake is one line on stderr (exit 2), and each subcommand's handler
    knows its own name (`args.command_prog`) for the one line its errors become."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")

    def set_defaults(self, **kwargs: object) -> None:
        if "func" in kwargs:
            kwargs.setdefault("command_prog", self.prog)
        super().set_defaults(**kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="embody", description=__doc__.splitlines()[0].strip(),
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"embody {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. The project's own errors (a bundle, dataset, motion file or robot that cannot be
    used) and the operating system's (a missing file, a folder that cannot be written) end as one line on
    stderr and exit status 2; anything else is a bug and keeps its traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (EmbodyError, OSError) as exc:
        print(f"{args.command_prog}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
