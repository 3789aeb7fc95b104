"""`/ws/status` (app/api/routes/status.py): the page's status pushed, each list only when it changed."""

from __future__ import annotations

import contextlib
import time

import pytest
from fastapi.testclient import TestClient

from app.wire.messages import ErrorMessage, StatusMessage
from tests.live import server_settings


def _status(ws) -> dict:
    msg = ws.receive_json()
    StatusMessage.model_validate(msg)  # the contract's model accepts what is sent
    assert msg["type"] == "status", msg
    return msg


def test_the_first_message_is_whole_and_matches_the_routes(client):
    with client.websocket_connect("/ws/status?interval_s=0.25") as ws:
        first = _status(ws)
    health = client.get("/api/health").json()
    assert first["health"]["model"] == health["model"] and first["health"]["robot"] == "gen3"
    assert first["models"] == client.get("/api/models").json() and len(first["models"]) >= 1
    assert first["recordings"] == client.get("/api/recordings").json() == []
    assert first["training"] == client.get("/api/training").json() == []


def test_a_list_comes_again_only_when_it_changed_or_on_refresh(client):
    with client.websocket_connect("/ws/status?interval_s=0.25") as ws:
        _status(ws)
        quiet = _status(ws)
        assert quiet["models"] is None and quiet["recordings"] is None and quiet["training"] is None
        assert quiet["health"]["status"] == "ok"  # health comes every time
        ws.send_text('{"type": "refresh"}')
        whole = _status(ws)
        assert whole["models"] is not None and whole["recordings"] == [] and whole["training"] == []

        rec = client.post("/api/recordings", json={"name": "pushed"}).json()["id"]
        changed = _status(ws)
        while changed["recordings"] is None:  # a message built before the recording started
            changed = _status(ws)
        assert [r["id"] for r in changed["recordings"]] == [rec] and changed["recordings"][0]["recording"]
        assert changed["models"] is None  # the models did not change
        client.post(f"/api/recordings/{rec}/stop")


def test_the_interval_is_kept(client):
    with client.websocket_connect("/ws/status?interval_s=0.5") as ws:
        _status(ws)
        t0 = time.monotonic()
        for _ in range(3):
            _status(ws)
        assert 1.2 < time.monotonic() - t0 < 6.0  # 1.5 s of intervals; a slow machine adds, never removes


@pytest.mark.parametrize("raw", ["abc", "0", "-1", "nan", "1e9"])
def test_a_bad_interval_is_refused_in_words_and_the_socket_stays(client, raw):
    with client.websocket_connect(f"/ws/status?interval_s={raw}") as ws:
        error = ErrorMessage.model_validate(ws.receive_json())
        assert "interval_s" in error.detail and raw in error.detail
        assert _status(ws)["models"] is not None  # then the status, at the default interval


@pytest.mark.parametrize("bad", ["not json", '{"type": "frame"}', '{"type": "refresh", "x": 1}', "[]",
                                 "x" * 5000])
def test_a_bad_client_message_gets_an_error_and_the_socket_stays(client, bad):
    with client.websocket_connect("/ws/status?interval_s=0.25") as ws:
        _status(ws)
        ws.send_text(bad)
        msg = ws.receive_json()
        while msg["type"] == "status":  # a status already on its way
            msg = ws.receive_json()
        assert msg["type"] == "error" and ("refresh" in msg["detail"] or "limit" in msg["detail"]), msg
        ws.send_bytes(b"\x00")
        msg = ws.receive_json()
        while msg["type"] == "status":
            msg = ws.receive_json()
        assert msg["type"] == "error" and "binary" in msg["detail"]
        ws.send_text('{"type": "refresh"}')
        msg = ws.receive_json()
        while msg["models"] is None:  # the refresh's whole message
            msg = _status(ws)


def test_with_a_token_the_socket_needs_it(tmp_path):
    from starlette.testclient import WebSocketDenialResponse

    from app.main import create_app

    settings = server_settings(tmp_path, host="0.0.0.0", api_token="s3cret")
    with TestClient(create_app(settings)) as c:
        for url, headers in (("/ws/status", {}), ("/ws/status?token=wrong", {}),
                             ("/ws/status", {"Authorization": "Bearer wrong"})):
            with pytest.raises(WebSocketDenialResponse) as denied, c.websocket_connect(url, headers=headers):
                pass
            assert denied.value.status_code == 401, url
        with c.websocket_connect("/ws/status?token=s3cret") as ws:
            assert _status(ws)["health"]["token_required"] is True
        with c.websocket_connect("/ws/status", headers={"Authorization": "Bearer s3cret"}) as ws:
            assert _status(ws)["models"] is not None


def test_sockets_over_the_cap_are_told_and_closed_and_a_place_frees_on_close(client):
    from starlette.websockets import WebSocketDisconnect

    from app.api.routes import status

    with contextlib.ExitStack() as stack:
        for _ in range(status.MAX_SOCKETS):
            _status(stack.enter_context(client.websocket_connect("/ws/status")))
        with client.websocket_connect("/ws/status") as extra:
            error = ErrorMessage.model_validate(extra.receive_json())
            assert "status sockets are open" in error.detail
            with pytest.raises(WebSocketDisconnect) as closed:
                extra.receive_json()
            assert closed.value.code == status.CLOSE_TOO_MANY
    with client.websocket_connect("/ws/status") as ws:  # all closed: room again
        assert _status(ws)["models"] is not None


def test_a_list_that_cannot_be_built_is_an_error_and_the_socket_goes_on(client, monkeypatch):
    from app.api.routes import status

    calls = {"n": 0}
    build = status.LISTS["recordings"]

    def flaky(service):
        calls["n"] += 1
        if calls["n"] == 1:
            raise OSError("recordings folder unreadable")
        return build(service)

    monkeypatch.setitem(status.LISTS, "recordings", flaky)  # the second list: the models were built before it
    with client.websocket_connect("/ws/status?interval_s=0.25") as ws:
        error = ErrorMessage.model_validate(ws.receive_json())
        assert "recordings folder unreadable" in error.detail
        after = _status(ws)  # whole: the failed message sent nothing, the models included
        assert after["models"] is not None and after["recordings"] == []
