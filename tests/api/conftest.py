from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.live import server_settings


@pytest.fixture
def client(tmp_path):
    """The app (shipped model, simulated Gen3, no Viser) through FastAPI's TestClient, which runs the lifespan."""
    from app.main import create_app

    with TestClient(create_app(server_settings(tmp_path))) as c:
        yield c
