"""Command-line flags generated from a pydantic-settings class, so a setting is declared once (its field).

Each field `some_name` becomes `--some-name` with the field's type (`int`, `float`, text), its `Literal`
choices, or `--some-name/--no-some-name` for a bool; the help is the field's description with its default and
its environment variable. Every flag defaults to None: a flag left out leaves the environment or the field's
default in charge, and only the flags given are passed on (`overrides`). `settings_table` writes the same
fields as a Markdown table (docs/configuration.md is generated with it: app/api/docs.py).
"""

from __future__ import annotations

import argparse
import os
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

from pydantic import ValidationError
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings


def _plain(annotation: Any) -> Any:
    """`X` of `X | None`."""
    if get_origin(annotation) in (Union, types.UnionType):
        options = [a for a in get_args(annotation) if a is not type(None)]
        if len(options) == 1:
            return options[0]
    return annotation


def _help(name: str, field: FieldInfo, env_prefix: str) -> str:
    default = field.get_default(call_default_factory=True)
    shown = "unset" if default is None else str(default)
    text = field.description or name.replace("_", " ")
    return f"{text} (default {shown}; env {env_prefix}{name.upper()})".replace("%", "%%")


def flags(name: str, field: FieldInfo, aliases: dict[str, list[str]] | None = None) -> list[str]:
    """The flags of field `name`: `--some-name` (`--some-name` / `--no-some-name` for a bool) and its aliases."""
    main = f"--{name.replace('_', '-')}"
    out = [main, f"--no-{main[2:]}"] if _plain(field.annotation) is bool else [main]
    return out + (aliases or {}).get(name, [])


def _shown_default(field: FieldInfo, prefix: str, root: Path | None) -> str:
    """The field's default as docs show it, whatever this machine's environment says (a default factory reads
    the environment: it is called without the `prefix` variables) and wherever the checkout is (a path inside
    `root` is shown relative to it)."""
    saved = {k: os.environ.pop(k) for k in list(os.environ) if prefix and k.startswith(prefix)}
    try:
        default = field.get_default(call_default_factory=True)
    finally:
        os.environ.update(saved)
    if default is None:
        return "unset"
    if isinstance(default, bool):
        return "true" if default else "false"
    if isinstance(default, Path) and root is not None and default.is_relative_to(root):
        return default.relative_to(root).as_posix() + "/"
    return f"`{default}`" if default != "" else "empty"


def _kind(field: FieldInfo) -> str:
    kind = _plain(field.annotation)
    if get_origin(kind) is Literal:
        return " \\| ".join(f"`{c}`" for c in get_args(kind))
    return {bool: "bool", int: "integer", float: "number", str: "text", Path: "path"}.get(kind, str(kind))


def settings_table(settings: type[BaseSettings], *, aliases: dict[str, list[str]] | None = None,
                   root: Path | None = None) -> str:
    """Every field of `settings` as a Markdown table: its flags, its environment variable, its type or choices,
    its default (`root`: paths inside it shown relative to it) and its description."""
    prefix = settings.model_config.get("env_prefix", "")
    rows = ["| flag | environment | value | default | what |", "|---|---|---|---|---|"]
    for name, field in settings.model_fields.items():
        text = (field.description or name.replace("_", " ")).replace("|", "\\|")
        shown = " ".join(f"`{f}`" for f in flags(name, field, aliases))
        rows.append(f"| {shown} | `{prefix}{name.upper()}` | {_kind(field)} | {_shown_default(field, prefix, root)} | {text} |")
    return "\n".join(rows) + "\n"


def add_settings_arguments(parser: argparse.ArgumentParser, settings: type[BaseSettings], *,
                           aliases: dict[str, list[str]] | None = None,
                           only: Callable[[str], bool] | None = None) -> None:
    """One flag per field of `settings` (plus `aliases[field]`, other spellings of the same flag); `only`: the
    fields it is given for (a command that takes a few of the settings)."""
    prefix = settings.model_config.get("env_prefix", "")
    for name, field in settings.model_fields.items():
        if only is not None and not only(name):
            continue
        flags = [f"--{name.replace('_', '-')}", *(aliases or {}).get(name, [])]
        kind = _plain(field.annotation)
        options: dict[str, Any] = {"dest": name, "default": None, "help": _help(name, field, prefix)}
        if kind is bool:
            options["action"] = argparse.BooleanOptionalAction
        elif get_origin(kind) is Literal:
            options["choices"] = [str(c) for c in get_args(kind)]
        elif kind in (int, float):
            options["type"] = kind
        elif kind not in (str, Path):
            raise TypeError(f"{settings.__name__}.{name}: no command-line form for {kind!r}")
        parser.add_argument(*flags, **options)


def overrides(args: argparse.Namespace, settings: type[BaseSettings]) -> dict[str, Any]:
    """The fields the command line set (the flags given), by field name."""
    return {name: getattr(args, name) for name in settings.model_fields if getattr(args, name, None) is not None}


def validation_message(exc: ValidationError) -> str:
    """A settings `ValidationError` in one line: `field: what is wrong; ...`."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err.get("loc", ()))
        msg = err.get("msg", "invalid").removeprefix("Value error, ")
        parts.append(f"--{where.replace('_', '-')}: {msg}" if where else msg)
    return "; ".join(parts)
