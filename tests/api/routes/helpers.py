"""Helpers for the route tests."""

from __future__ import annotations

import io

from fastapi.testclient import TestClient


def upload(client: TestClient, data: bytes, name: str = "m.safetensors", headers: dict | None = None):
    """`POST /api/models` with `data` as the uploaded file."""
    return client.post("/api/models", files={"file": (name, io.BytesIO(data), "application/octet-stream")},
                       headers=headers or {})
