"""`GET /api/health` (app/api/routes/health.py) through the ASGI app."""

from __future__ import annotations


def test_health_reports_model_robot_and_safety(client):
    r = client.get("/api/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["robot"] == "gen3"
    assert body["model"] and body["estopped"] is False
    assert body["operator"]["connected"] is False
