"""The workcell in the console: the scene's view draws the workcell it is sent and redraws when a new one comes;
an edit there is validated as `PUT /api/scene` does, sent as a command, validated again on the service's side and
swapped in on the service's loop; the feeder sends the new workcell back to the scene's process."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from app.robots.workcell import Sphere, save_scene
from tests.recording.bundles import ensure_bundle
from tests.waiting import wait_until


@pytest.fixture(scope="module")
def console_server(tmp_path_factory):
    from tests.live import run_server, server_settings

    tmp = tmp_path_factory.mktemp("workcell")
    ensure_bundle(tmp / "models")
    with run_server(server_settings(tmp, viser=True, viser_port=0)) as live:
        assert live.app.state.console.wait_ready(90)
        yield live


@pytest.fixture(scope="module")
def scene():
    """The scene's side in this process, its commands collected."""
    from app.console.scene import Console, SceneFeed
    from app.robots.description import get_robot

    sent: list = []
    console = Console(SceneFeed(), 0, get_robot("gen3"), send=sent.append)
    console.sent = sent
    yield console
    console.stop()


def test_the_default_workcell_is_drawn_and_listed(console_server, scene):
    view = scene.workcell
    view.show(console_server.service.scene)
    assert len(view._nodes) == 2
    assert list(view.choice.options) == ["table", "operator"]
    assert "2 objects, 2 checked" in view.summary.content
    wait_until(lambda: console_server.app.state.console.sent["workcells"] >= 1)  # fed to the scene's process


def test_the_table_drawn_is_the_workcells_at_its_size_and_no_other(scene):
    from app.console.scene import STAND_SIDE
    from app.robots.workcell import TABLE_SIZE, default_scene

    scene.workcell.show(default_scene())
    boxes = {name: h for name, h in scene.server.scene._handle_from_node_name.items()
             if type(h).__name__ == "BoxHandle"}
    table = boxes["/base/workcell/0_table"]
    assert tuple(table.dimensions) == pytest.approx(TABLE_SIZE)
    assert tuple(table.position) == pytest.approx((0.0, 0.0, -TABLE_SIZE[2] / 2))
    # the only other box below the arm is the stand that holds the mounting plane up, narrower than the table
    own = {n: h for n, h in boxes.items() if not n.startswith(("/base/workcell/", "/base/targets/"))}
    assert list(own) == ["/stand"] and max(own["/stand"].dimensions[:2]) == STAND_SIDE < TABLE_SIZE[0]


def test_an_edit_is_validated_then_swapped_in_and_redrawn(console_server, scene, tmp_path):
    view = scene.workcell
    service, host = console_server.service, console_server.app.state.console
    view.show(service.scene)
    with pytest.raises(ValidationError):
        view.edited("operator", True, (0.1, -1.0, 0.1), (-0.5, 0.5, 1.0))  # negative size
    view.choice.value = "operator"
    view.enabled.value, view.position.value, view.size.value = False, (0.1, -1.2, 0.15), (1.0, 0.4, 1.9)
    scene.sent.clear()
    view._apply()
    [command] = scene.sent
    assert command.name == "set_scene"
    sent_before = host.sent["workcells"]
    host.actions.run(command)  # what the feeder does with it
    wait_until(lambda: not service.scene.objects[1].enabled)
    assert "operator" not in service.arm.status.collision["objects"]  # a disabled object is not checked
    wait_until(lambda: host.sent["workcells"] > sent_before)  # the new workcell went to the scene's process
    view.show(service.scene)
    assert "2 objects, 1 checked" in view.summary.content
    # a whole scene from a file
    path = tmp_path / "cell.json"
    save_scene(service.scene.model_copy(update={"objects": [Sphere(name="ball", shape="sphere", radius=0.1)]}), path)
    view.path.value = str(path)
    scene.sent.clear()
    view._load()
    host.actions.run(scene.sent[0])
    wait_until(lambda: [o.name for o in service.scene.objects] == ["ball"])
    view.show(service.scene)
    assert list(view.choice.options) == ["ball"] and len(view._nodes) == 1


def test_an_invalid_scene_from_the_panel_changes_nothing(console_server, monkeypatch):
    from app.console.protocol import Command

    host, service = console_server.app.state.console, console_server.service
    before = service.scene
    # the host's feeder drains the notification queue towards the browsers at any moment: spy on what is queued
    shown: list = []
    queue = host.actions.notify
    monkeypatch.setattr(host.actions, "notify", lambda title, body, color="blue": (
        shown.append((title, color)), queue(title, body, color)))
    host.actions.run(Command("set_scene", {"scene": {"objects": [{"name": "x", "shape": "sphere", "radius": -1}]}}))
    host.actions.run(Command("load_scene", {"path": "/nonexistent/cell.json"}))
    wait_until(lambda: len(shown) >= 2)  # both refusals told
    assert service.scene is before
    assert [color for _, color in shown] == ["red", "red"], shown
