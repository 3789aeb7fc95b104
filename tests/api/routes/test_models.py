"""`/api/models` (app/api/routes/models.py): list, download, upload (refused when unsafe or wrong), activate,
roll back."""

from __future__ import annotations

import pickle

import numpy as np
from fastapi.testclient import TestClient

from tests.api.routes.helpers import upload as _upload
from tests.live import DEFAULT_BUNDLE, server_settings


def test_models_list_marks_the_active_one(client):
    models = client.get("/api/models").json()
    assert len(models) >= 1
    active = client.get("/api/models/active").json()
    assert [m["id"] for m in models if m["active"]] == [active["id"]]
    assert client.get(f"/api/models/{active['id']}").json()["robot"] == "gen3"
    download = client.get(f"/api/models/{active['id']}/download")
    assert download.status_code == 200
    assert download.content == DEFAULT_BUNDLE.read_bytes()  # the stored file, byte for byte


def test_upload_of_garbage_is_refused_and_active_model_untouched(client):
    before = client.get("/api/models/active").json()["id"]
    files_before = sorted(p.name for p in client.app.state.service.settings.models_dir.iterdir())
    r = _upload(client, b"this is not a model at all" * 10)
    assert r.status_code == 400
    assert "invalid bundle" in r.json()["detail"]
    assert client.get("/api/models/active").json()["id"] == before
    assert sorted(p.name for p in client.app.state.service.settings.models_dir.iterdir()) == files_before


def test_upload_of_a_pickle_is_refused_without_unpickling(client, tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    r = _upload(client, pickle.dumps(Exploit()), name="model.pt")
    assert r.status_code == 400
    assert not marker.exists()


def test_upload_of_a_bundle_with_wrong_shapes_names_the_tensor(client, tmp_path):
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    with safe_open(str(DEFAULT_BUNDLE), framework="numpy") as fh:
        meta = dict(fh.metadata())
    tensors = load_file(str(DEFAULT_BUNDLE))
    name = next(k for k in sorted(tensors) if k.startswith("mapper.") and tensors[k].ndim == 2)
    tensors[name] = np.zeros((tensors[name].shape[0] + 1, tensors[name].shape[1]), dtype=tensors[name].dtype)
    meta["id"] = "tampered0001"
    bad = tmp_path / "bad.safetensors"
    save_file(tensors, str(bad), metadata=meta)
    r = _upload(client, bad.read_bytes())
    assert r.status_code == 400
    assert name in r.json()["detail"], r.json()
    assert f"has shape {list(tensors[name].shape)}" in r.json()["detail"]  # the wrong shape it was given


def test_upload_of_a_foreign_robot_bundle_is_refused(client, tmp_path):
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    with safe_open(str(DEFAULT_BUNDLE), framework="numpy") as fh:
        meta = dict(fh.metadata())
    meta["robot"] = "panda"
    meta["id"] = "foreign00001"
    bad = tmp_path / "foreign.safetensors"
    save_file(load_file(str(DEFAULT_BUNDLE)), str(bad), metadata=meta)
    r = _upload(client, bad.read_bytes())
    assert r.status_code == 400
    assert "panda" in r.json()["detail"]


def test_oversized_upload_is_refused_with_413(tmp_path):
    from app.main import create_app

    with TestClient(create_app(server_settings(tmp_path, max_upload_bytes=4096))) as c:
        r = _upload(c, b"\0" * 100_000)
        assert r.status_code == 413
        assert "limit" in r.json()["detail"]


def test_valid_upload_is_stored_then_activated_and_rolled_back(client, tmp_path):
    from tests.teleop.helpers import perturbed_bundle

    original = client.get("/api/models/active").json()["id"]
    new_id = perturbed_bundle(DEFAULT_BUNDLE, tmp_path / "other.safetensors")
    r = _upload(client, (tmp_path / "other.safetensors").read_bytes())
    assert r.status_code == 201, r.text
    assert r.json()["id"] == new_id
    assert _upload(client, (tmp_path / "other.safetensors").read_bytes()).status_code == 409
    assert client.get("/api/models/active").json()["id"] == original  # stored, not active
    r = client.post(f"/api/models/{new_id}/activate")
    assert r.status_code == 200 and r.json()["id"] == new_id
    r = client.post("/api/models/rollback")
    assert r.status_code == 200 and r.json()["id"] == original


def test_activating_an_unknown_model_is_404_and_lists_stored_ones(client):
    r = client.post("/api/models/nope/activate")
    assert r.status_code == 404
    assert "stored:" in r.json()["detail"]
