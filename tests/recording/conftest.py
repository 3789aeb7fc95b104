from __future__ import annotations

import pytest

from tests.recording.bundles import ensure_bundle


@pytest.fixture
def rec_server(tmp_path):
    """A live server (no Viser) whose models folder holds a bundle; `.service`, `.http_url`, `.operator_url`."""
    from tests.live import run_server, server_settings

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path)) as live:
        yield live
