"""A page of another site, in the operator's own browser, can drive nothing, reset nothing and read nothing
(app/api/origin_guard.py): every socket and every mutating route refuses a foreign `Origin`, a
`Sec-Fetch-Site: cross-site` request and a foreign `Host` (DNS rebinding), and nothing changes; the same requests
from the service's own origin, or from a client that sends no Origin, go through."""

from __future__ import annotations

import asyncio
import base64
import os

import httpx
import pytest
import websockets

from tests.live import fresh_status, run_server, server_settings

EVIL = "http://evil.example"
SOCKETS = ("/ws/operator", "/ws/robot", "/ws/status")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with run_server(server_settings(tmp_path_factory.mktemp("hostile"))) as server:
        yield server


def _mutating_routes(live) -> list[tuple[str, str]]:
    """(method, path) of every POST, PUT, PATCH and DELETE the app declares, path parameters filled in."""
    out = []
    for path, item in httpx.get(live.http_url + "/openapi.json").json()["paths"].items():
        for method in item:
            if method.upper() in ("POST", "PUT", "PATCH", "DELETE"):
                filled = path
                while "{" in filled:
                    start = filled.index("{")
                    filled = filled[:start] + "x" + filled[filled.index("}", start) + 1:]
                out.append((method.upper(), filled))
    return out


async def _handshake(port: int, path: str, headers: dict[str, str]) -> int:
    """The HTTP status a raw WebSocket upgrade request to `path` with exactly `headers` gets (101: accepted)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    key = base64.b64encode(os.urandom(16)).decode()
    lines = [f"GET {path} HTTP/1.1", "Upgrade: websocket", "Connection: Upgrade", f"Sec-WebSocket-Key: {key}",
             "Sec-WebSocket-Version: 13", *(f"{k}: {v}" for k, v in headers.items())]
    writer.write(("\r\n".join(lines) + "\r\n\r\n").encode())
    try:
        status_line = await asyncio.wait_for(reader.readline(), 10)
    finally:
        writer.close()
    return int(status_line.split()[1])


def _own(live) -> dict[str, str]:
    return {"Host": f"127.0.0.1:{live.port}"}


def test_every_mutating_route_refuses_a_foreign_origin_before_anything_runs(live):
    routes = _mutating_routes(live)
    assert len(routes) >= 12, routes  # the app's whole set: estop, reset, models, training, recordings, scene...
    with httpx.Client(base_url=live.http_url) as http:
        for method, path in routes:
            r = http.request(method, path, headers={"Origin": EVIL}, content=b"{}")
            assert r.status_code == 403, (method, path, r.status_code)
            assert "Origin 'http://evil.example' is not this service's own" in r.json()["detail"]
            r = http.request(method, path, headers={"Sec-Fetch-Site": "cross-site"}, content=b"{}")
            assert r.status_code == 403, (method, path, r.status_code)
            assert "cross-site" in r.json()["detail"]
            r = http.request(method, path, headers={"Host": "evil.example"}, content=b"{}")
            assert r.status_code == 403, (method, path, r.status_code)
            assert "Host 'evil.example' does not name this service" in r.json()["detail"]


def test_refused_requests_change_nothing_and_the_own_origin_goes_through(live):
    service = live.service
    model = service.active.id
    with httpx.Client(base_url=live.http_url) as http:
        own = {"Origin": f"http://127.0.0.1:{live.port}"}
        assert http.post("/api/robot/estop", headers=own).status_code == 200
        assert fresh_status(service).estopped
        hostile = ({"Origin": EVIL}, {"Origin": f"http://127.0.0.1:{live.port + 1}"}, {"Origin": "null"},
                   {"Sec-Fetch-Site": "cross-site", "Content-Type": "text/plain"}, {"Host": "evil.example"})
        for headers in hostile:
            assert http.post("/api/robot/reset", headers=headers).status_code == 403, headers
            assert http.post(f"/api/models/{model}/activate", headers=headers).status_code == 403
            assert http.post("/api/models/rollback", headers=headers).status_code == 403
            assert http.post("/api/recordings", headers=headers, json={}).status_code == 403
            assert http.post("/api/training", headers=headers, json={"kind": "mapper"}).status_code == 403
        assert fresh_status(service).estopped  # still latched, as the servo loop holds it
        assert service.active.id == model
        assert http.get("/api/recordings").json() == []  # no recording started
        assert http.get("/api/training").json() == []  # no job created
        # the service's own pages, by any loopback name of its port, and clients with no Origin at all
        for origin in (f"http://127.0.0.1:{live.port}", f"http://localhost:{live.port}"):
            assert http.post("/api/robot/estop", headers={"Origin": origin}).status_code == 200
        assert http.post("/api/robot/reset", headers={"Origin": f"http://localhost:{live.port}",
                                                      "Sec-Fetch-Site": "same-origin"}).status_code == 200
        assert not fresh_status(service).estopped
        assert http.post("/api/robot/estop").status_code == 200
        assert http.post("/api/robot/reset", headers={"Host": f"localhost:{live.port}"}).status_code == 200


def test_a_rebinding_page_reads_nothing(live):
    """DNS rebinding: a page of evil.example whose name now resolves to 127.0.0.1 sends `Host: evil.example`."""
    with httpx.Client(base_url=live.http_url) as http:
        for path in ("/api/recordings", "/api/models", f"/api/models/{live.service.active.id}/download",
                     "/api/robot/state", "/openapi.json", "/", "/api/health"):
            r = http.get(path, headers={"Host": f"evil.example:{live.port}"})
            assert r.status_code == 403, (path, r.status_code)
            assert http.get(path, headers=_own(live)).status_code == 200, path
        # a cross-origin read from a page of another site is refused as well (it could not read it anyway)
        assert http.get("/api/recordings", headers={"Origin": EVIL}).status_code == 403


@pytest.mark.parametrize("path", SOCKETS)
def test_each_socket_refuses_a_foreign_origin_or_host_and_takes_its_own(live, path):
    async def scenario() -> None:
        port = live.port
        assert await _handshake(port, path, {**_own(live), "Origin": EVIL}) == 403
        assert await _handshake(port, path, {**_own(live), "Origin": f"http://127.0.0.1:{port + 1}"}) == 403
        assert await _handshake(port, path, {"Host": "evil.example"}) == 403
        assert await _handshake(port, path, {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}) \
            == 403
        assert await _handshake(port, path, {**_own(live), "Origin": f"http://127.0.0.1:{port}"}) == 101
        assert await _handshake(port, path, {"Host": f"localhost:{port}", "Origin": f"http://localhost:{port}"}) == 101
        assert await _handshake(port, path, _own(live)) == 101  # no Origin: a bridge, not a page

    asyncio.run(scenario())


def test_a_foreign_page_cannot_take_over_the_operator_socket(live):
    """The attack as a page would make it: hello with takeover. The socket never opens, so no welcome, no frame."""
    async def scenario() -> None:
        frames = live.service.counters["frames"]
        with pytest.raises(websockets.InvalidStatus) as refused:
            async with websockets.connect(live.operator_url, origin=EVIL) as ws:
                await ws.send('{"type": "hello", "takeover": true}')
        assert refused.value.response.status_code == 403
        assert live.service.counters["frames"] == frames
        assert live.service.operator.current is None
        async with websockets.connect(live.operator_url) as ws:  # a bridge (no Origin) still drives
            assert '"welcome"' in await asyncio.wait_for(ws.recv(), 10)

    asyncio.run(scenario())


def test_the_allowlists_admit_a_reverse_proxy(tmp_path):
    settings = server_settings(tmp_path, allowed_hosts="robot.lab.example",
                               allowed_origins="https://robot.lab.example")
    with run_server(settings) as live, httpx.Client(base_url=live.http_url) as http:
        proxied = {"Host": "robot.lab.example", "Origin": "https://robot.lab.example"}
        assert http.post("/api/robot/estop", headers=proxied).status_code == 200
        assert http.post("/api/robot/estop", headers={"Host": "other.lab.example"}).status_code == 403
        assert http.post("/api/robot/estop", headers={**proxied, "Origin": "https://other.lab.example"}) \
            .status_code == 403
