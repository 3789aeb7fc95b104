"""The OpenAPI document (app/api/openapi.py) names every route, and `/docs` serves."""

from __future__ import annotations


def test_openapi_documents_the_routes(client):
    spec = client.get("/openapi.json").json()
    for path in ("/api/health", "/api/robot/state", "/api/robot/estop", "/api/models", "/api/training",
                 "/api/models/{model_id}/activate", "/api/training/{job_id}"):
        assert path in spec["paths"], path
    assert client.get("/docs").status_code == 200
