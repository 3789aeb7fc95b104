"""With an API token (always, beyond loopback), every route but the health check and the page needs it, reads
included: as `Authorization: Bearer`, `?token=` or the cookie a valid `?token=` leaves. Without a token (a
loopback-only service) everything stays open."""

from __future__ import annotations

import asyncio

import httpx
import pytest
import websockets

from tests.live import run_server, server_settings
from tests.recording.bundles import ensure_bundle

TOKEN = "s3cret-tok"
READS = ("/api/robot/state", "/api/models", "/api/models/active", "/api/recordings", "/api/training",
         "/openapi.json", "/docs", "/scene/", "/api/models/default/download", "/api/recordings/x")


@pytest.fixture(scope="module")
def gated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gated")
    ensure_bundle(tmp / "models")
    with run_server(server_settings(tmp, api_token=TOKEN)) as live:
        yield live


@pytest.fixture(scope="module")
def model_id(gated) -> str:
    models = httpx.get(gated.http_url + "/api/models", headers={"Authorization": f"Bearer {TOKEN}"}).json()
    return models[0]["id"]


@pytest.mark.parametrize("path", READS)
def test_every_read_without_the_token_is_401(gated, path):
    r = httpx.get(gated.http_url + path)
    assert r.status_code == 401, (path, r.status_code)
    assert r.headers["www-authenticate"] == "Bearer"
    assert "token" in r.json()["detail"]
    wrong = httpx.get(gated.http_url + path, headers={"Authorization": "Bearer wrong"})
    assert wrong.status_code == 401
    assert httpx.get(gated.http_url + path, params={"token": "wrong"}).status_code == 401


def test_downloads_of_a_model_and_of_the_model_list_need_the_token(gated, model_id):
    url = f"{gated.http_url}/api/models/{model_id}/download"
    assert httpx.get(url).status_code == 401
    r = httpx.get(url, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200 and len(r.content) > 1000


def test_the_token_works_as_header_query_and_the_cookie_a_query_leaves(gated):
    url = gated.http_url + "/api/robot/state"
    assert httpx.get(url, headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    r = httpx.get(url, params={"token": TOKEN})
    assert r.status_code == 200
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"embody_token={TOKEN};") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    assert httpx.get(url, cookies={"embody_token": TOKEN}).status_code == 200
    assert httpx.get(url, cookies={"embody_token": "nope"}).status_code == 401


def test_health_the_page_and_its_files_stay_open_and_say_a_token_is_needed(gated):
    health = httpx.get(gated.http_url + "/api/health")
    assert health.status_code == 200 and health.json()["token_required"] is True
    page = httpx.get(gated.http_url + "/")
    assert page.status_code == 200 and "/static/app.js" in page.text
    assert httpx.get(gated.http_url + "/static/app.js").status_code == 200


def test_a_cookie_does_not_replace_the_bearer_header_on_mutating_routes(gated):
    """The cookie is for reads (the scene, downloads): a cross-site form could carry it, so the e-stop, the
    model switch and the rest keep needing the header."""
    r = httpx.post(gated.http_url + "/api/robot/reset", cookies={"embody_token": TOKEN})
    assert r.status_code == 401
    assert httpx.post(gated.http_url + "/api/robot/reset",
                      headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200


def test_the_scene_socket_without_the_token_is_refused_with_401(gated):
    async def scenario() -> None:
        with pytest.raises(websockets.InvalidStatus) as caught:
            async with websockets.connect(gated.http_url.replace("http", "ws") + "/scene"):
                pass
        assert caught.value.response.status_code == 401
        with pytest.raises(websockets.InvalidStatus) as caught:
            async with websockets.connect(gated.http_url.replace("http", "ws") + "/scene/?token=wrong"):
                pass
        assert caught.value.response.status_code == 401

    asyncio.run(scenario())


def test_the_operator_and_robot_sockets_keep_their_own_check(gated):
    async def scenario() -> None:
        with pytest.raises(websockets.InvalidStatus):
            async with websockets.connect(gated.robot_url) as ws:
                await ws.recv()
        async with websockets.connect(gated.robot_url + f"?token={TOKEN}") as ws:
            await ws.close()

    asyncio.run(scenario())


def test_without_a_token_every_read_is_open(tmp_path):
    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path)) as live:
        assert httpx.get(live.http_url + "/api/health").json()["token_required"] is False
        for path in ("/api/robot/state", "/api/models", "/api/recordings", "/docs"):
            assert httpx.get(live.http_url + path).status_code == 200, path
        # no scene in this service: the proxy says so instead of a 401
        assert httpx.get(live.http_url + "/scene/").status_code == 503
