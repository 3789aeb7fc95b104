"""The error body every route documents for its failures: `{"detail": "what went wrong"}`."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel


class ErrorDetail(BaseModel):
    detail: str


_TEXT = {400: "Invalid content", 401: "Missing or wrong API token", 404: "Not found", 409: "Conflict",
         413: "Too large", 503: "The servo loop is restarting"}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for the given error status codes, all with the `ErrorDetail` body."""
    return {code: {"model": ErrorDetail, "description": _TEXT.get(code, "Error")} for code in codes}
