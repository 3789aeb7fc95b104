"""The workcell in the console: drawn from the service's scene, redrawn when it changes, edited through the
same validation as `PUT /api/scene` and swapped in on the service's loop."""

from __future__ import annotations

import socket
import time

import pytest
from pydantic import ValidationError

from app.robots.workcell import Sphere, save_scene
from tests.recording.bundles import ensure_bundle


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def console_server(tmp_path_factory):
    from tests.live import run_server, server_settings

    tmp = tmp_path_factory.mktemp("workcell")
    ensure_bundle(tmp / "models")
    with run_server(server_settings(tmp, viser=True, viser_port=_free_port())) as live:
        yield live


def _wait(predicate, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.02)
    return predicate()


def test_the_default_workcell_is_drawn_and_listed(console_server):
    view = console_server.app.state.console.workcell
    view.refresh()
    assert len(view._nodes) == 2
    assert list(view.choice.options) == ["table", "operator"]
    assert "2 objects, 2 checked" in view.summary.content


def test_an_edit_is_validated_then_swapped_in_and_redrawn(console_server, tmp_path):
    view = console_server.app.state.console.workcell
    service = console_server.service
    with pytest.raises(ValidationError):
        view.edited("operator", True, (0.1, -1.0, 0.1), (-0.5, 0.5, 1.0))  # negative size
    scene = view.edited("operator", False, (0.1, -1.2, 0.15), (1.0, 0.4, 1.9))
    console_server.app.state.console.panel._on_loop(service.set_scene, scene)
    assert _wait(lambda: service.scene is scene)
    assert not service.scene.objects[1].enabled
    assert [e for e in service.collision.entries if e[1] == "operator"] == []  # a disabled object is not checked
    view.refresh()
    assert "2 objects, 1 checked" in view.summary.content
    # a whole scene from a file
    path = tmp_path / "cell.json"
    save_scene(scene.model_copy(update={"objects": [Sphere(name="ball", shape="sphere", radius=0.1)]}), path)
    view.path.value = str(path)
    view._load()
    assert _wait(lambda: [o.name for o in service.scene.objects] == ["ball"])
    view.refresh()
    assert list(view.choice.options) == ["ball"] and len(view._nodes) == 1
