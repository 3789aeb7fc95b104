"""Upload attacks: each refused, the active model unchanged, nothing left half-written in models/."""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.live import DEFAULT_BUNDLE, server_settings


@pytest.fixture
def client(tmp_path):
    from app.main import create_app

    with TestClient(create_app(server_settings(tmp_path))) as c:
        yield c


def _state(client: TestClient) -> tuple[str, list[str]]:
    folder = client.app.state.service.settings.models_dir
    return client.get("/api/models/active").json()["id"], sorted(p.name for p in folder.iterdir())


def _upload(client: TestClient, data: bytes):
    return client.post("/api/models", files={"file": ("x.safetensors", io.BytesIO(data), "application/octet-stream")})


def _truncated() -> bytes:
    data = DEFAULT_BUNDLE.read_bytes()
    return data[: len(data) // 2]


def _wrong_shapes() -> bytes:
    from safetensors import safe_open
    from safetensors.numpy import load_file, save

    with safe_open(str(DEFAULT_BUNDLE), framework="numpy") as fh:
        meta = dict(fh.metadata())
    tensors = load_file(str(DEFAULT_BUNDLE))
    name = next(k for k in sorted(tensors) if k.startswith("vae.") and tensors[k].ndim == 2)
    tensors[name] = np.zeros((3, 3), dtype=tensors[name].dtype)
    return save(tensors, metadata=meta)


class _Exploit:
    """Unpickling it would create `marker`."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w').close()",))


ATTACKS = {
    "pickle": lambda marker: pickle.dumps({"state_dict": _Exploit(marker)}),
    "torch checkpoint": lambda marker: b"PK\x03\x04" + b"\0" * 2000,
    "wrong shapes": lambda marker: _wrong_shapes(),
    "truncated": lambda marker: _truncated(),
    "empty": lambda marker: b"",
    "header lies about its length": lambda marker: (10**12).to_bytes(8, "little") + b"{}",
}


@pytest.mark.parametrize("name", list(ATTACKS))
def test_attack_is_refused_and_nothing_changes(client, name, tmp_path):
    marker = tmp_path / "pwned"
    before = _state(client)
    r = _upload(client, ATTACKS[name](marker))
    assert 400 <= r.status_code < 500, (name, r.status_code, r.text)
    assert r.json()["detail"]
    assert _state(client) == before
    assert not marker.exists()


def test_a_100_mb_upload_is_refused_before_it_is_stored(client):
    before = _state(client)
    r = _upload(client, b"\0" * 100_000_000)
    assert r.status_code == 413
    assert _state(client) == before
