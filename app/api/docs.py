"""The service's reference, generated: docs/api.md's tables from the OpenAPI document (the REST routes and their
request bodies) and from app/wire/messages.py (the WebSocket messages' fields), docs/configuration.md's table
from `Settings` (every field: its flag, its `EMBODY_*` variable, its default, its description).

Each generated part sits in its file between two markers (`<!-- generated: NAME ... -->` and
`<!-- end: NAME -->`); the prose around them is written by hand. `python -m app.api.docs` rewrites the parts in
place; `--check` only says which file differs (exit 1). tests/test_docs.py fails when a committed file differs
from what this gives, so a new route, message field or setting reaches the docs with the change that makes it.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from fastapi import FastAPI

from app import __version__
from app.api.openapi import document_messages
from app.api.routers import ROUTERS
from app.core.config import FLAG_ALIASES, Settings
from app.core.paths import ROOT
from app.core.settings_args import settings_table
from app.wire.messages import MESSAGES

DOCS: Final = ROOT / "docs"
_REF = "#/components/schemas/"
_METHODS = ("get", "post", "put", "patch", "delete")


def openapi_document() -> dict[str, Any]:
    """The OpenAPI document of the app's routes (`ROUTERS`, as `create_app` includes them, and the messages'
    schemas), without building a service."""
    app = FastAPI(title="embody", version=__version__)
    for router in ROUTERS:
        app.include_router(router)
    document_messages(app)
    return app.openapi()


# -- Markdown of a JSON schema --------------------------------------------------------------------------------
def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _type(schema: dict[str, Any]) -> str:
    """A property's type in a few words: `integer`, `number \\| null`, `12 × number`, `ToolPoseMessage`."""
    if "$ref" in schema:
        return f"`{schema['$ref'].removeprefix(_REF)}`"
    if "const" in schema:
        return f'`"{schema["const"]}"`'
    if "enum" in schema:
        return " \\| ".join(f"`{v}`" for v in schema["enum"])
    if "anyOf" in schema:
        return " \\| ".join(_type(s) for s in schema["anyOf"])
    kind = schema.get("type", "any")
    if kind == "array":
        items = _type(schema.get("items", {}))
        lo, hi = schema.get("minItems"), schema.get("maxItems")
        return f"{lo} × {items}" if lo is not None and lo == hi else f"array of {items}"
    if kind == "object" and isinstance(schema.get("additionalProperties"), dict):
        return f"object of {_type(schema['additionalProperties'])}"
    return str(kind)


def _default(schema: dict[str, Any], required: bool) -> str:
    if required:
        return "required"
    if "const" in schema:
        return "always"
    if "default" not in schema:
        return "optional"
    value = schema["default"]
    return "null" if value is None else f"`{value!r}`".replace("'", '"').replace("True", "true").replace(
        "False", "false")


def fields_table(schema: dict[str, Any]) -> str:
    """A model's JSON schema as a Markdown table: each property's name, type, default and description."""
    required = set(schema.get("required", ()))
    rows = ["| field | type | default | what |", "|---|---|---|---|"]
    for name, prop in schema.get("properties", {}).items():
        rows.append(f"| `{name}` | {_type(prop)} | {_default(prop, name in required)} | "
                    f"{_cell(prop.get('description', ''))} |")
    if schema.get("additionalProperties") is True:
        rows.append("| (any other) | | | fields of their own, by kind |")
    return "\n".join(rows)


def _models(names: list[str], schemas: dict[str, dict[str, Any]]) -> str:
    parts = []
    for name in names:
        schema = schemas[name]
        head = f"#### `{name}`"
        const = schema.get("properties", {}).get("type", {}).get("const")
        if const:
            head += f' (`"type": "{const}"`)'
        parts.append(head)
        if schema.get("description"):
            parts.append(_cell(schema["description"]))
        parts.append(fields_table(schema))
    return "\n\n".join(parts) + "\n"


# -- the blocks -----------------------------------------------------------------------------------------------
def _what(op: dict[str, Any]) -> str:
    """A route's first paragraph of its docstring (else FastAPI's summary of its name)."""
    text = (op.get("description") or "").strip().split("\n\n")[0]
    return _cell(text) or op.get("summary", "")


def _body(op: dict[str, Any]) -> str:
    content = op.get("requestBody", {}).get("content", {})
    for media, spec in content.items():
        schema = spec.get("schema", {})
        refs = [s["$ref"] for s in [schema, *schema.get("anyOf", [])] if "$ref" in s]
        if media.startswith("multipart/"):
            return "multipart form"
        if refs:
            name = refs[0].removeprefix(_REF)
            return f"[`{name}`](#{name.lower()})" + ("" if op["requestBody"].get("required") else " (optional)")
    return ""


def rest_table(doc: dict[str, Any] | None = None) -> str:
    """Every REST route of the OpenAPI document: method and path, what it does, its body, its status codes."""
    doc = doc or openapi_document()
    rows = ["| route | what | body | answers |", "|---|---|---|---|"]
    for path, ops in doc["paths"].items():
        for method in _METHODS:
            if method in ops:
                op = ops[method]
                codes = ", ".join(sorted(op.get("responses", {})))
                rows.append(f"| `{method.upper()} {path}` | {_what(op)} | {_body(op)} | {codes} |")
    return "\n".join(rows) + "\n"


def request_bodies(doc: dict[str, Any] | None = None) -> str:
    """The JSON request bodies the routes take, field by field."""
    doc = doc or openapi_document()
    schemas = doc["components"]["schemas"]
    names: list[str] = []
    for ops in doc["paths"].values():
        for op in ops.values():
            for spec in op.get("requestBody", {}).get("content", {}).values():
                schema = spec.get("schema", {})
                for s in [schema, *schema.get("anyOf", [])]:
                    name = s.get("$ref", "").removeprefix(_REF)
                    if name and not name.startswith("Body_") and name not in names:
                        names.append(name)
    return _models(names, schemas)


def message_fields(doc: dict[str, Any] | None = None) -> str:
    """Every WebSocket message (`MESSAGES`) and the models nested in them, field by field."""
    doc = doc or openapi_document()
    schemas = doc["components"]["schemas"]
    names = [m.__name__ for m in MESSAGES.values()]
    nested = sorted({ref.removeprefix(_REF) for n in names for ref in re.findall(r"#/components/schemas/\w+",
                                                                                str(schemas[n]))} - set(names))
    return _models(names + nested, schemas)


def configuration_table() -> str:
    return settings_table(Settings, aliases=FLAG_ALIASES, root=ROOT)


#: Each generated block: its file and what fills it.
BLOCKS: Final[dict[str, tuple[Path, Callable[[], str]]]] = {
    "rest": (DOCS / "api.md", rest_table),
    "request-bodies": (DOCS / "api.md", request_bodies),
    "messages": (DOCS / "api.md", message_fields),
    "settings": (DOCS / "configuration.md", configuration_table),
}


def begin(name: str) -> str:
    return f"<!-- generated: {name} (python -m app.api.docs writes it; edit its source, not this) -->"


def end(name: str) -> str:
    return f"<!-- end: {name} -->"


def fill(text: str, blocks: dict[str, str]) -> str:
    """`text` with each named block's content replaced; `ValueError` when a block's markers are missing."""
    for name, body in blocks.items():
        start, stop = begin(name), end(name)
        if text.count(start) != 1 or text.count(stop) != 1 or text.index(start) > text.index(stop):
            raise ValueError(f"block {name!r}: expected one {start!r} followed by one {stop!r}")
        head, rest = text.split(start, 1)
        _, tail = rest.split(stop, 1)
        text = f"{head}{start}\n{body}{stop}{tail}"
    return text


def generated() -> dict[Path, str]:
    """Each file with generated blocks, as it should read now (its prose as committed)."""
    by_file: dict[Path, dict[str, str]] = {}
    for name, (path, render) in BLOCKS.items():
        by_file.setdefault(path, {})[name] = render()
    return {path: fill(path.read_text(), blocks) for path, blocks in by_file.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.api.docs", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 when a file differs")
    args = parser.parse_args(argv)
    stale = []
    for path, text in generated().items():
        if path.read_text() != text:
            stale.append(path)
            if not args.check:
                path.write_text(text)
    for path in stale:
        print(f"{'differs' if args.check else 'rewrote'}: {path.relative_to(ROOT)}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
