"""`/api/recordings` (app/api/routes/recordings.py) against a real server: a name in use is refused and nothing
is overwritten, bad requests and unknown ids get a clear error, mutating routes need the token."""

from __future__ import annotations

import json

import httpx
import pytest

from tests.recording.bundles import ensure_bundle


def test_a_name_in_use_is_refused_and_nothing_is_overwritten(rec_server):
    with httpx.Client(base_url=rec_server.http_url) as http:
        first = http.post("/api/recordings", json={"name": "same"}).json()
        r = http.post("/api/recordings", json={"name": "same"})
        assert r.status_code == 409 and "same" in r.json()["detail"]
        http.post(f"/api/recordings/{first['id']}/stop")
        before = (rec_server.service.settings.recordings_dir / first["file"]).read_bytes()
        r = http.post("/api/recordings", json={"name": "same"})
        assert r.status_code == 409
        assert (rec_server.service.settings.recordings_dir / first["file"]).read_bytes() == before


@pytest.mark.parametrize("body, status, fragment", [
    ({"name": "../evil"}, 400, "invalid"),
    ({"name": ""}, 400, "invalid"),
    ({"name": "ok", "kind": "holiday"}, 422, "kind"),  # FastAPI's validation of the body's shape
    ({}, 422, "name"),
])
def test_bad_recording_requests_get_a_clear_error(rec_server, body, status, fragment):
    r = httpx.post(rec_server.http_url + "/api/recordings", json=body)
    assert r.status_code == status
    assert fragment in json.dumps(r.json()["detail"])


def test_unknown_ids_give_404_and_a_running_recording_cannot_be_deleted(rec_server):
    with httpx.Client(base_url=rec_server.http_url) as http:
        assert http.get("/api/recordings/nope").status_code == 404
        assert http.post("/api/recordings/nope/stop").status_code == 404
        assert http.delete("/api/recordings/nope").status_code == 404
        assert http.get("/api/recordings/..%2F..%2Fetc%2Fpasswd").status_code == 404
        # ids no file can have here (the OpenAPI fuzzer found a 500 on the first): too long, a NUL byte
        for bad in ("\u1e70" * 200, "a%00b"):
            for method, path in (("GET", f"/api/recordings/{bad}"), ("POST", f"/api/recordings/{bad}/stop"),
                                 ("DELETE", f"/api/recordings/{bad}")):
                assert http.request(method, path).status_code == 404, (method, path[:40])
        r = http.post("/api/training", json={"kind": "mapper", "recordings": ["\u1e70" * 200]})
        assert r.status_code == 404, r.text
        rec = http.post("/api/recordings", json={"name": "busy"}).json()
        r = http.delete(f"/api/recordings/{rec['id']}")
        assert r.status_code == 409 and "in progress" in r.json()["detail"]
        http.post(f"/api/recordings/{rec['id']}/stop")
        assert http.post(f"/api/recordings/{rec['id']}/stop").status_code == 409
        assert http.delete(f"/api/recordings/{rec['id']}").status_code == 200
        assert http.get("/api/recordings").json() == []


def test_mutating_recording_routes_need_the_token_when_one_is_set(tmp_path):
    from tests.live import run_server, server_settings

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path, api_token="s3cret")) as live:
        r = httpx.post(live.http_url + "/api/recordings", json={"name": "x"})
        assert r.status_code == 401
        r = httpx.post(live.http_url + "/api/recordings", json={"name": "x"},
                       headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 201
        assert httpx.get(live.http_url + "/api/recordings").status_code == 401  # reads need it too
        assert httpx.get(live.http_url + "/api/recordings",
                         headers={"Authorization": "Bearer s3cret"}).status_code == 200
