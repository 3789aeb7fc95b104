"""Subcommand handlers imported when they run: `embody --help` then loads no torch, pinocchio or FastAPI."""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable


def lazy(target: str) -> Callable[[argparse.Namespace], int]:
    """A handler `"package.module:function"` imported only when its subcommand runs."""
    module_name, func_name = target.split(":")

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module_name), func_name)(args)

    return run
