"""The scene through the app's port at `/scene/`: 401 without the token (page and socket), 403 from a foreign
origin, the scene with it (a Viser client's handshake and its first messages, and a real Chromium rendering it
inside the page at `/`), and Viser's own port listening on loopback only and answering only the service."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import httpx
import pytest
import websockets

from tests.browser.test_console_browser import ARGS, CHROMIUM, _require_browser
from tests.live import run_server, server_settings
from tests.recording.bundles import ensure_bundle
from tests.waiting import wait_until

TOKEN = "scene-tok"



def _subprotocol() -> str:
    import viser

    return f"viser-v{viser.__version__}"


def _wait_scene(live, timeout: float = 90.0) -> dict:
    def started() -> dict | None:
        health = httpx.get(live.http_url + "/api/health").json()
        return health if health.get("scene_path") else None

    return wait_until(started, timeout, interval=0.2, what="the scene to start")


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of the sockets listening on `port` (Linux: /proc/net/tcp and tcp6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, _, hexport = local.partition(":")
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                found.add(addr)
    return found


@pytest.fixture(scope="module")
def gated_scene(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scene")
    ensure_bundle(tmp / "models")
    with run_server(server_settings(tmp, viser=True, viser_port=0, api_token=TOKEN)) as live:
        _wait_scene(live)
        yield live


def test_viser_listens_on_loopback_only(gated_scene):
    port = httpx.get(gated_scene.http_url + "/api/health").json()["viser_port"]
    addresses = _listening_addresses(port)
    assert addresses == {"0100007F"}, addresses  # 127.0.0.1, nothing on 0.0.0.0 or another interface


def test_visers_own_port_answers_only_the_service(gated_scene):
    """Any page can reach loopback: Viser's port refuses every request without the scene's secret, which only the
    service's `/scene/` route (behind the Host, Origin and token rules) adds."""
    port = httpx.get(gated_scene.http_url + "/api/health").json()["viser_port"]
    assert httpx.get(f"http://127.0.0.1:{port}/").status_code == 403
    assert httpx.get(f"http://127.0.0.1:{port}/", headers={"X-Embody-Scene-Secret": "guess"}).status_code == 403
    assert httpx.get(f"http://127.0.0.1:{port}/", headers=gated_scene.service.scene_headers).status_code == 200

    async def handshake(**kw) -> int:
        try:
            async with websockets.connect(f"ws://127.0.0.1:{port}/", subprotocols=[_subprotocol()], **kw):
                return 101
        except websockets.InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(handshake()) == 403
    assert asyncio.run(handshake(origin=f"http://127.0.0.1:{port}")) == 403
    assert asyncio.run(handshake(additional_headers=gated_scene.service.scene_headers)) == 101


def test_the_scene_socket_refuses_a_foreign_origin_even_with_the_token(gated_scene):
    ws_url = gated_scene.http_url.replace("http", "ws") + "/scene"

    async def handshake(origin: str) -> int:
        try:
            async with websockets.connect(ws_url, subprotocols=[_subprotocol()], origin=origin,
                                          additional_headers={"Cookie": f"embody_token={TOKEN}"}):
                return 101
        except websockets.InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(handshake("http://evil.example")) == 403
    assert asyncio.run(handshake(f"http://127.0.0.1:{gated_scene.port + 1}")) == 403
    assert asyncio.run(handshake(gated_scene.http_url)) == 101


def test_the_scene_page_needs_the_token_and_is_served_with_it(gated_scene):
    url = gated_scene.http_url + "/scene/"
    assert httpx.get(url).status_code == 401
    r = httpx.get(url, params={"token": TOKEN})
    assert r.status_code == 200 and "<html" in r.text.lower()
    assert r.headers["set-cookie"].startswith(f"embody_token={TOKEN};")
    again = httpx.get(url, cookies={"embody_token": TOKEN})
    assert again.status_code == 200 and again.content == r.content
    assert httpx.get(gated_scene.http_url + "/scene", params={"token": TOKEN},
                     follow_redirects=False).headers["location"] == f"/scene/?token={TOKEN}"


def test_the_scene_socket_relays_viser_with_the_token_and_refuses_without(gated_scene):
    ws_url = gated_scene.http_url.replace("http", "ws") + "/scene"

    async def scenario() -> int:
        with pytest.raises(websockets.InvalidStatus) as caught:
            async with websockets.connect(ws_url, subprotocols=[_subprotocol()]):
                pass
        assert caught.value.response.status_code == 401
        got = 0
        async with websockets.connect(ws_url, subprotocols=[_subprotocol()], max_size=None,
                                      additional_headers={"Cookie": f"embody_token={TOKEN}"}) as ws:
            assert ws.subprotocol == _subprotocol()
            deadline = time.monotonic() + 20
            while got < 200_000 and time.monotonic() < deadline:  # the scene's meshes arrive
                got += len(await asyncio.wait_for(ws.recv(), 10))
        return got

    assert asyncio.run(scenario()) >= 200_000


@pytest.mark.slow
def test_a_browser_with_the_token_sees_the_scene_inside_the_page(gated_scene):
    _require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            denied = browser.new_page()
            response = denied.goto(gated_scene.http_url + "/scene/")
            assert response is not None and response.status == 401
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(gated_scene.http_url + f"/?token={TOKEN}")
            page.wait_for_selector("#models tbody tr", timeout=30_000)  # the reads passed with the token
            assert page.get_attribute("#scene", "src") == "/scene/"
            frame = page.frame_locator("#scene")
            frame.locator("canvas").first.wait_for(timeout=60_000)
            frame.get_by_text("E-STOP").first.wait_for(timeout=60_000)  # the panel came over the proxied socket
        finally:
            browser.close()
