"""The workcell in the Viser scene, and its editor in the GUI panel.

In the scene's process: draws every object of the service's workcell (app/robots/workcell.py; the service's
process sends it as `Workcell` whenever it is replaced) translucent under the robot's base frame (red: checked,
grey: disabled) and redraws when a new one arrives (a `PUT /api/scene` or an edit here). The "Workcell" folder
lists the objects; for the chosen one: enabled, position and size, applied with "Apply"; "Load scene file"
replaces the whole scene from a JSON file on the server. Every edit builds a complete new scene and validates
it as `PUT /api/scene` does, then sends it as a `set_scene` command (`load_scene` for a file): the service's
side validates it again and swaps it in on its event loop (the safety filter's owner); an invalid edit is shown
as a notification and changes nothing.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from app.console.protocol import Command
from app.robots.workcell import SCENE_ADAPTER, Box, Cylinder, Plane, Scene, Sphere

log = logging.getLogger("embody.console")

CHECKED_COLOR = (220, 70, 60)
DISABLED_COLOR = (150, 150, 150)
OPACITY = 0.3
PLANE_EXTENT = 3.0  # m, the side of the square a plane is drawn as


def _wxyz(rpy: tuple[float, float, float]) -> tuple[float, float, float, float]:
    r, p, y = (v / 2.0 for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def _size(obj: Any) -> tuple[float, float, float]:
    if isinstance(obj, Box):
        return obj.size
    if isinstance(obj, Sphere):
        return (obj.radius, obj.radius, obj.radius)
    if isinstance(obj, Cylinder):
        return (obj.radius, obj.radius, obj.length)
    return (PLANE_EXTENT, PLANE_EXTENT, 0.001)


class WorkcellView:
    """Scene nodes for the workcell under `root`, and the panel's "Workcell" folder."""

    def __init__(self, server: Any, panel: Any, root: str = "/base/workcell") -> None:
        self.server, self.panel, self.root = server, panel, root
        self._drawn: Scene = Scene(objects=[])
        self._nodes: list[Any] = []
        gui = server.gui
        with gui.add_folder("Workcell", expand_by_default=False):
            self.summary = gui.add_markdown("")
            self.choice = gui.add_dropdown("Object", self._names() or ["(none)"])
            self.enabled = gui.add_checkbox("Enabled (checked)", initial_value=True)
            self.position = gui.add_vector3("Position (m)", initial_value=(0.0, 0.0, 0.0), step=0.01)
            self.size = gui.add_vector3("Size (m)", initial_value=(0.1, 0.1, 0.1), step=0.01,
                                        min=(0.001, 0.001, 0.001))
            self.apply_btn = gui.add_button("Apply")
            self.path = gui.add_text("Scene file", initial_value="")
            self.load_btn = gui.add_button("Load scene file")
        self.choice.on_update(lambda _: self._show_choice())
        self.apply_btn.on_click(lambda _: self._apply())
        self.load_btn.on_click(lambda _: self._load())

    # -- drawing ----------------------------------------------------------------------------------------------
    def show(self, scene: Scene) -> None:
        """Draw `scene` unless it is the one drawn (each `Workcell` message is a new one)."""
        if scene is self._drawn:
            return
        for node in self._nodes:
            node.remove()
        self._nodes = [self._draw(i, o) for i, o in enumerate(scene.objects)]
        self._drawn = scene
        checked = sum(o.enabled for o in scene.objects)
        self.summary.content = f"{len(scene.objects)} objects, {checked} checked"
        names = self._names()
        self.choice.options = names or ["(none)"]
        self._show_choice()

    def _draw(self, i: int, obj: Any) -> Any:
        scene = self.server.scene
        name = f"{self.root}/{i}_{obj.name}"
        color = CHECKED_COLOR if obj.enabled else DISABLED_COLOR
        pose = {"position": obj.pose.xyz, "wxyz": _wxyz(obj.pose.rpy)}
        if isinstance(obj, Sphere):
            return scene.add_icosphere(name, radius=obj.radius, color=color, opacity=OPACITY, **pose)
        if isinstance(obj, Cylinder):
            return scene.add_cylinder(name, radius=obj.radius, height=obj.length, color=color, opacity=OPACITY, **pose)
        if isinstance(obj, Plane):
            return scene.add_box(name, color=color, dimensions=(PLANE_EXTENT, PLANE_EXTENT, 0.002), opacity=OPACITY,
                                 **pose)
        return scene.add_box(name, color=color, dimensions=obj.size, opacity=OPACITY, **pose)

    # -- editing ----------------------------------------------------------------------------------------------
    def _names(self) -> list[str]:
        return [o.name for o in self._drawn.objects]

    def _chosen(self) -> Any | None:
        return next((o for o in self._drawn.objects if o.name == self.choice.value), None)

    def _show_choice(self) -> None:
        obj = self._chosen()
        if obj is None:
            return
        self.enabled.value = obj.enabled
        self.position.value = obj.pose.xyz
        self.size.value = _size(obj)

    def edited(self, name: str, enabled: bool, position: tuple[float, float, float],
               size: tuple[float, float, float]) -> Scene:
        """The current scene with object `name` changed (validated in full; raises `ValidationError`)."""
        doc = self._drawn.model_dump(mode="json")
        for o in doc["objects"]:
            if o["name"] != name:
                continue
            o["enabled"] = bool(enabled)
            o["pose"]["xyz"] = [float(v) for v in position]
            if o["shape"] == "box":
                o["size"] = [float(v) for v in size]
            elif o["shape"] == "sphere":
                o["radius"] = float(size[0])
            elif o["shape"] == "cylinder":
                o["radius"], o["length"] = float(size[0]), float(size[2])
        return SCENE_ADAPTER.validate_python(doc, strict=False)

    def _apply(self) -> None:
        try:
            scene = self.edited(str(self.choice.value), bool(self.enabled.value), tuple(self.position.value),
                                tuple(self.size.value))
        except ValidationError as err:
            self._notify("invalid edit", str(err.errors()[0]["msg"]))
            return
        self.panel.send(Command("set_scene", {"scene": scene.model_dump(mode="json")}))

    def _load(self) -> None:
        self.panel.send(Command("load_scene", {"path": str(Path(str(self.path.value)).expanduser())}))

    def _notify(self, title: str, body: str) -> None:
        log.warning("workcell: %s: %s", title, body)
        for client in self.server.get_clients().values():
            client.add_notification(title, body, color="red", auto_close_seconds=5.0)
