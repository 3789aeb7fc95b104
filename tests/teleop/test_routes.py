"""Every REST route through httpx on the ASGI app (FastAPI's TestClient runs the lifespan)."""

from __future__ import annotations

import io
import pickle
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from tests.live import DEFAULT_BUNDLE, server_settings


@pytest.fixture
def client(tmp_path):
    from app.main import create_app

    with TestClient(create_app(server_settings(tmp_path))) as c:
        yield c


def _upload(client: TestClient, data: bytes, name: str = "m.safetensors", headers: dict | None = None):
    return client.post("/api/models", files={"file": (name, io.BytesIO(data), "application/octet-stream")},
                       headers=headers or {})


def test_health_reports_model_robot_and_safety(client):
    r = client.get("/api/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["robot"] == "gen3"
    assert body["model"] and body["estopped"] is False
    assert body["operator"]["connected"] is False


def test_robot_state_has_joints_and_tool_pose(client):
    body = client.get("/api/robot/state").json()
    assert len(body["q"]) == 7 and len(body["tool"]["xyz"]) == 3 and len(body["tool"]["quat_wxyz"]) == 4
    assert body["joint_names"][0] == "joint_1"
    assert abs(np.linalg.norm(body["tool"]["quat_wxyz"]) - 1) < 1e-6


def test_estop_latches_until_reset(client):
    assert client.post("/api/robot/estop").json() == {"estopped": True}
    assert client.get("/api/robot/state").json()["estopped"] is True
    assert client.get("/api/health").json()["estopped"] is True
    assert client.post("/api/robot/reset").json() == {"estopped": False}
    assert client.get("/api/robot/state").json()["estopped"] is False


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


def test_unknown_training_job_is_404(client):
    assert client.get("/api/training/doesnotexist").status_code == 404
    assert client.delete("/api/training/doesnotexist").status_code == 404


def test_training_with_unknown_recording_is_404(client):
    r = client.post("/api/training", json={"kind": "mapper", "recordings": ["missing"]})
    assert r.status_code == 404
    assert "missing" in r.json()["detail"]


def test_training_request_is_validated(client):
    r = client.post("/api/training", json={"kind": "everything"})
    assert r.status_code == 422


def test_binding_beyond_loopback_without_token_refuses_to_start(tmp_path):
    with pytest.raises(ValidationError, match="API token is required"):
        server_settings(tmp_path, host="0.0.0.0")


def test_with_a_token_every_mutating_route_requires_it(tmp_path):
    from app.main import create_app

    settings = server_settings(tmp_path, host="0.0.0.0", api_token="s3cret")
    with TestClient(create_app(settings)) as c:
        assert c.get("/api/health").status_code == 200  # reading stays open
        for path in ("/api/robot/estop", "/api/robot/reset", "/api/models/x/activate", "/api/models/rollback"):
            assert c.post(path).status_code == 401, path
        assert c.post("/api/training", json={}).status_code == 401
        assert _upload(c, b"x").status_code == 401
        assert c.post("/api/recordings", json={}).status_code == 401
        for method, path in (("DELETE", "/api/training/nojob"), ("POST", "/api/recordings/norec/stop"),
                             ("DELETE", "/api/recordings/norec")):
            assert c.request(method, path).status_code == 401, (method, path)
            assert c.request(method, path, headers={"Authorization": "Bearer wrong"}).status_code == 401
            # with the token the route itself answers: the id is unknown
            assert c.request(method, path, headers={"Authorization": "Bearer s3cret"}).status_code == 404
        auth = {"Authorization": "Bearer s3cret"}
        assert c.post("/api/robot/estop", headers=auth).status_code == 200
        assert c.post("/api/robot/estop", headers={"Authorization": "Bearer wrong"}).status_code == 401


def test_openapi_documents_the_routes(client):
    spec = client.get("/openapi.json").json()
    for path in ("/api/health", "/api/robot/state", "/api/robot/estop", "/api/models", "/api/training",
                 "/api/models/{model_id}/activate", "/api/training/{job_id}"):
        assert path in spec["paths"], path
    assert client.get("/docs").status_code == 200


def _wait_job(client: TestClient, job_id: str, timeout: float = 240.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/training/{job_id}").json()
        if job["state"] not in ("queued", "running"):
            return job
        time.sleep(0.25)
    raise TimeoutError(f"training job {job_id} still running")


@pytest.mark.slow
def test_mapper_retrain_leaves_a_new_bundle_that_is_not_active(client):
    active = client.get("/api/models/active").json()["id"]
    r = client.post("/api/training", json={"kind": "mapper", "steps": 150})
    assert r.status_code == 202, r.text
    job = _wait_job(client, r.json()["id"])
    assert job["state"] == "succeeded", job
    assert job["bundle_id"] and job["bundle_id"] != active
    ids = [m["id"] for m in client.get("/api/models").json()]
    assert job["bundle_id"] in ids
    assert client.get("/api/models/active").json()["id"] == active
    assert job["losses"], "the job reported its losses"


@pytest.mark.slow
def test_training_process_killed_mid_run_is_failed_with_no_partial_bundle(client):
    import os
    import signal

    service = client.app.state.service
    files_before = set(p.name for p in service.settings.models_dir.iterdir())
    r = client.post("/api/training", json={"kind": "mapper", "steps": 100_000})
    job_id = r.json()["id"]
    deadline = time.monotonic() + 60
    while client.get(f"/api/training/{job_id}").json()["step"] < 1 and time.monotonic() < deadline:
        time.sleep(0.1)
    os.kill(service.training.pid(job_id), signal.SIGKILL)
    job = _wait_job(client, job_id, timeout=30)
    assert job["state"] == "failed"
    assert set(p.name for p in service.settings.models_dir.iterdir()) == files_before


@pytest.mark.slow
def test_cancelled_training_leaves_nothing(client):
    service = client.app.state.service
    files_before = set(p.name for p in service.settings.models_dir.iterdir())
    job_id = client.post("/api/training", json={"kind": "mapper", "steps": 100_000}).json()["id"]
    deadline = time.monotonic() + 60
    while client.get(f"/api/training/{job_id}").json()["step"] < 1 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.delete(f"/api/training/{job_id}").status_code == 200
    job = _wait_job(client, job_id, timeout=30)
    assert job["state"] == "cancelled"
    assert set(p.name for p in service.settings.models_dir.iterdir()) == files_before
