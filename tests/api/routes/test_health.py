"""`GET /api/health` (app/api/routes/health.py) through the ASGI app."""

from __future__ import annotations


def test_health_reports_model_robot_and_safety(client):
    r = client.get("/api/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["robot"] == "gen3"
    assert body["model"] and body["estopped"] is False
    assert body["operator"]["connected"] is False


def test_health_names_the_event_loop_the_settings_chose():
    """`event_loop` (EMBODY_EVENT_LOOP): auto runs on uvloop where it is installed (a dependency off Windows),
    asyncio on asyncio's own loop; health says which one the control path runs on."""
    import importlib.util

    import httpx

    from app.core.config import Settings
    from app.embedded import run_server

    expected = {"asyncio": "asyncio", "auto": "uvloop" if importlib.util.find_spec("uvloop") else "asyncio"}
    for choice, name in expected.items():
        with run_server(Settings(port=0, viser=False, event_loop=choice)) as server:
            assert httpx.get(f"http://127.0.0.1:{server.port}/api/health").json()["event_loop"] == name
