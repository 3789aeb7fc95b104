"""The panel's workcell edits on the service's side take `PUT /api/scene`'s path: the driver's side of the new
scene is built in a worker thread, never on the event loop the control path runs on, then swapped in on the loop;
a scene the driver cannot take changes nothing and the panel says why."""

from __future__ import annotations

import asyncio
import threading

from app.console.panel_actions import PanelActions
from app.console.protocol import Command
from app.robots.driver import SceneModelError
from app.robots.workcell import Box, Pose, Scene, default_scene, save_scene
from tests.waiting import wait_until

BOX = Box(name="crate", shape="box", size=(0.1, 0.1, 0.1), pose=Pose(xyz=(0.5, -0.4, 0.3)))


def _with_box() -> dict:
    return Scene(objects=[*default_scene().objects, BOX]).model_dump(mode="json")


def _loop_thread(service) -> int:
    async def ident() -> int:
        return threading.get_ident()
    return asyncio.run_coroutine_threadsafe(ident(), service.loop).result(5)


def _spy(service, monkeypatch, fail: bool = False) -> list[tuple[int, bool]]:
    """Record, for every build of the driver's side of a scene, its thread and whether an event loop runs there."""
    calls: list[tuple[int, bool]] = []
    prepare = service.driver.prepare_scene

    def spy(scene):
        try:
            asyncio.get_running_loop()
            on_a_loop = True
        except RuntimeError:
            on_a_loop = False
        calls.append((threading.get_ident(), on_a_loop))
        if fail:
            raise SceneModelError("the physics simulation cannot take this scene: test")
        return prepare(scene)

    monkeypatch.setattr(service.driver, "prepare_scene", spy)
    return calls


def test_a_panel_edit_builds_the_drivers_scene_off_the_loop_then_swaps_it_in(rec_server, tmp_path, monkeypatch):
    service = rec_server.service
    calls = _spy(service, monkeypatch)
    actions = PanelActions(service)
    loop_thread = _loop_thread(service)
    actions.run(Command("set_scene", {"scene": _with_box()}))
    wait_until(lambda: [o.name for o in service.scene.objects] == ["table", "operator", "crate"])
    assert [n for n in actions.notifications if n.color == "red"] == []
    assert len(calls) == 1 and calls[0][0] != loop_thread and not calls[0][1]
    assert any(e[1] == "crate" for e in service.collision.entries)  # the safety filter checks it
    # a scene file from the panel goes the same way
    path = tmp_path / "cell.json"
    save_scene(default_scene(), path)
    actions.run(Command("load_scene", {"path": str(path)}))
    wait_until(lambda: [o.name for o in service.scene.objects] == ["table", "operator"])
    assert len(calls) == 2 and calls[1][0] != loop_thread and not calls[1][1]


def test_a_scene_the_driver_cannot_take_from_the_panel_changes_nothing_and_says_why(rec_server, monkeypatch):
    service = rec_server.service
    calls = _spy(service, monkeypatch, fail=True)
    actions = PanelActions(service)
    before, entries = service.scene, service.collision.entries
    actions.run(Command("set_scene", {"scene": _with_box()}))
    wait_until(lambda: any(n.color == "red" for n in actions.notifications))
    [note] = list(actions.notifications)
    assert "cannot take this scene" in note.body
    assert len(calls) == 1 and not calls[0][1]
    assert service.scene is before and service.collision.entries is entries
