"""The token rule (app/api/token_gate.py): beyond loopback a token is required, and then every mutating route
needs it."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from tests.api.routes.helpers import upload as _upload
from tests.live import server_settings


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
