"""The panel's workcell edits on the web process's side take `PUT /api/scene`'s path: the servo loop builds its
side of the new scene and swaps it in between two ticks (tests/servo/test_loop.py: off the tick thread); a scene
the loop cannot take changes nothing and the panel says why."""

from __future__ import annotations

from app.console.panel_actions import PanelActions
from app.console.protocol import Command
from app.robots.workcell import Box, Pose, Scene, default_scene, save_scene
from app.servo.messages import PrepareScene
from app.teleop.servo_link import CommandFailed
from tests.waiting import wait_until

BOX = Box(name="crate", shape="box", size=(0.1, 0.1, 0.1), pose=Pose(xyz=(0.5, -0.4, 0.3)))


def _with_box() -> dict:
    return Scene(objects=[*default_scene().objects, BOX]).model_dump(mode="json")


def _checked(service) -> list[str]:
    return service.arm.status.collision["objects"]


def test_a_panel_edit_reaches_the_servo_loops_guard(rec_server, tmp_path):
    service = rec_server.service
    actions = PanelActions(service)
    actions.run(Command("set_scene", {"scene": _with_box()}))
    wait_until(lambda: [o.name for o in service.scene.objects] == ["table", "operator", "crate"])
    assert [n for n in actions.notifications if n.color == "red"] == []
    assert _checked(service) == ["table", "operator", "crate"]  # the servo loop's safety filter checks it
    # a scene file from the panel goes the same way
    path = tmp_path / "cell.json"
    save_scene(default_scene(), path)
    actions.run(Command("load_scene", {"path": str(path)}))
    wait_until(lambda: [o.name for o in service.scene.objects] == ["table", "operator"])
    assert _checked(service) == ["table", "operator"]


def test_a_scene_the_loop_cannot_take_from_the_panel_changes_nothing_and_says_why(rec_server, monkeypatch):
    service = rec_server.service
    request = service.servo.request

    async def refusing(make, *args, **kwargs):
        if isinstance(make(0), PrepareScene):  # as the servo loop answers a scene its driver cannot take
            raise CommandFailed("the physics simulation cannot take this scene: test", "SceneModelError")
        return await request(make, *args, **kwargs)

    monkeypatch.setattr(service.servo, "request", refusing)
    actions = PanelActions(service)
    before, checked = service.scene, _checked(service)
    actions.run(Command("set_scene", {"scene": _with_box()}))
    wait_until(lambda: any(n.color == "red" for n in actions.notifications))
    [note] = list(actions.notifications)
    assert "cannot take this scene" in note.body
    assert service.scene is before and _checked(service) == checked
