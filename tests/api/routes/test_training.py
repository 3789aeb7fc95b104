"""`/api/training` (app/api/routes/training.py): validation, unknown ids, and real jobs (slow): a retrain leaves a
new bundle, not an active one; a killed or cancelled job leaves nothing."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.waiting import wait_until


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


def _wait_job(client: TestClient, job_id: str, timeout: float = 240.0) -> dict:
    def finished() -> dict | None:
        job = client.get(f"/api/training/{job_id}").json()
        return job if job["state"] not in ("queued", "running") else None

    return wait_until(finished, timeout, interval=0.25, what=f"training job {job_id} to finish")


def _wait_first_step(client: TestClient, job_id: str) -> None:
    wait_until(lambda: client.get(f"/api/training/{job_id}").json()["step"] >= 1, 60, interval=0.1,
               what=f"training job {job_id}'s first step")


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
    _wait_first_step(client, job_id)
    os.kill(service.training.pid(job_id), signal.SIGKILL)
    job = _wait_job(client, job_id, timeout=30)
    assert job["state"] == "failed"
    assert set(p.name for p in service.settings.models_dir.iterdir()) == files_before


@pytest.mark.slow
def test_cancelled_training_leaves_nothing(client):
    service = client.app.state.service
    files_before = set(p.name for p in service.settings.models_dir.iterdir())
    job_id = client.post("/api/training", json={"kind": "mapper", "steps": 100_000}).json()["id"]
    _wait_first_step(client, job_id)
    assert client.delete(f"/api/training/{job_id}").status_code == 200
    job = _wait_job(client, job_id, timeout=30)
    assert job["state"] == "cancelled"
    assert set(p.name for p in service.settings.models_dir.iterdir()) == files_before
