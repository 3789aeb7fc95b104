"""The OpenAPI document, with the WebSocket messages (app.wire.messages) among its component schemas: OpenAPI
has no words for a WebSocket, so clients of `/ws/operator`, `/ws/robot` and `/ws/status` find the messages' schemas
there."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from app.wire.messages import MESSAGES

_REF = "#/components/schemas/{model}"


def message_schemas() -> dict[str, dict[str, Any]]:
    """Each wire message's JSON schema by model name (nested models as their own entries)."""
    out: dict[str, dict[str, Any]] = {}
    for model in MESSAGES.values():
        schema = model.model_json_schema(ref_template=_REF, mode="serialization")
        out.update(schema.pop("$defs", {}))
        out[model.__name__] = schema
    return out


def document_messages(app: FastAPI) -> None:
    """Make `app.openapi()` add the message schemas to what FastAPI generates from the routes."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()
            schemas = schema.setdefault("components", {}).setdefault("schemas", {})
            for name, body in message_schemas().items():
                schemas.setdefault(name, body)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
