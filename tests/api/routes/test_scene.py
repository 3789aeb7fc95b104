"""`GET`/`PUT /api/scene` (app/api/routes/scene.py): validated in full, swapped whole, persisted atomically,
token-guarded."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.robots.workcell import MAX_OBJECTS, default_scene, load_scene
from tests.live import server_settings

BALL = {"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.5, 0.3, 0.4], "rpy": [0, 0, 0]}}


@pytest.fixture
def client(tmp_path):
    from app.main import create_app

    with TestClient(create_app(server_settings(tmp_path, scene=tmp_path / "scene.json"))) as c:
        yield c


def _checked(client: TestClient) -> list[str]:
    """The workcell objects the servo loop's collision guard checks (its last status)."""
    return client.app.state.service.arm.status.collision["objects"]


def _objects(client: TestClient) -> list[dict]:
    r = client.get("/api/scene")
    assert r.status_code == 200
    return r.json()["objects"]


def test_the_default_scene_is_served_and_checked(client):
    names = [o["name"] for o in _objects(client)]
    assert names == [o.name for o in default_scene().objects]
    assert _checked(client) == names  # the servo loop checks them: collision checking is on by default


def test_a_valid_scene_is_swapped_in_whole_and_persisted(client, tmp_path):
    scene = {"objects": [*_objects(client), BALL]}
    r = client.put("/api/scene", json=scene)
    assert r.status_code == 200, r.text
    assert [o["name"] for o in _objects(client)] == ["table", "operator", "ball"]
    assert _checked(client) == ["table", "operator", "ball"]  # the servo loop checks it from now on
    assert [o.name for o in load_scene(tmp_path / "scene.json").objects] == ["table", "operator", "ball"]


def _bad_scenes() -> list[tuple[str, object]]:
    box = {"name": "b", "shape": "box", "size": [0.1, 0.1, 0.1]}
    return [
        ("unknown shape", {"objects": [{"name": "c", "shape": "cone", "radius": 0.1}]}),
        ("negative size", {"objects": [{**box, "size": [0.1, -0.1, 0.1]}]}),
        ("zero radius", {"objects": [{"name": "s", "shape": "sphere", "radius": 0}]}),
        ("NaN", '{"objects": [{"name": "s", "shape": "sphere", "radius": NaN}]}'),
        ("infinite pose", '{"objects": [{"name": "b", "shape": "box", "size": [1, 1, 1], '
                          '"pose": {"xyz": [Infinity, 0, 0]}}]}'),
        ("10,000 objects", {"objects": [{**box, "name": f"b{i}"} for i in range(10_000)]}),
        (f"{MAX_OBJECTS + 1} objects", {"objects": [{**box, "name": f"b{i}"} for i in range(MAX_OBJECTS + 1)]}),
        ("wrong types", {"objects": [{**box, "size": "big"}]}),
        ("string number", {"objects": [{"name": "s", "shape": "sphere", "radius": "0.1"}]}),
        ("objects not a list", {"objects": {"name": "s"}}),
        ("unknown field", {"objects": [{**box, "colour": "red"}]}),
        ("duplicate names", {"objects": [box, box]}),
        ("bad name", {"objects": [{**box, "name": "a/b:c"}]}),
        ("huge size", {"objects": [{**box, "size": [1e9, 1, 1]}]}),
        ("not JSON", "{objects"),
        ("a list", [1, 2]),
    ]


@pytest.mark.parametrize(("case", "body"), _bad_scenes(), ids=[c for c, _ in _bad_scenes()])
def test_bad_scenes_are_refused_with_a_clear_4xx_and_nothing_changes(client, tmp_path, case, body):
    before = _objects(client)
    checked = _checked(client)
    kwargs = {"content": body} if isinstance(body, str) else {"json": body}
    r = client.put("/api/scene", headers={"content-type": "application/json"}, **kwargs)
    assert r.status_code in (413, 422), (case, r.status_code, r.text)
    detail = r.json()["detail"]
    assert isinstance(detail, str) and (detail.startswith("invalid scene") or "larger than" in detail)
    assert _objects(client) == before
    assert _checked(client) == checked
    assert not (tmp_path / "scene.json").exists()
    assert client.get("/api/health").status_code == 200


def test_put_scene_needs_the_token_when_there_is_one(tmp_path):
    from app.main import create_app

    with TestClient(create_app(server_settings(tmp_path, api_token="s3cret"))) as c:
        body = {"objects": [BALL]}
        auth = {"Authorization": "Bearer s3cret"}
        assert c.put("/api/scene", json=body).status_code == 401
        assert c.put("/api/scene", json=body, headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert [o["name"] for o in c.get("/api/scene", headers=auth).json()["objects"]] == ["table", "operator"]
        ok = c.put("/api/scene", json=body, headers=auth)
        assert ok.status_code == 200
        assert [o["name"] for o in c.get("/api/scene", headers=auth).json()["objects"]] == ["ball"]
