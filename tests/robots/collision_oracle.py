"""An independent evaluation of the collision model for the tests: Pinocchio's forward kinematics and coal's
distances on the same capsules (`CollisionModel.geometry_model`) and the same workcell objects, nothing of
`app.robots.collision_kernel` in the path."""

from __future__ import annotations

from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from app.core.paths import ROOT
from app.robots.collision import CollisionModel
from app.robots.kinematics import Kinematics
from app.robots.workcell import Box, Cylinder, Plane, Scene, Sphere


def gen3_assets() -> Path | None:
    """Kinova's Gen3 meshes and SRDF (the project's shared folder, not tracked in the repository)."""
    for base in (ROOT.parent, ROOT.parent.parent):
        candidate = base / "shared" / "assets" / "gen3"
        if (candidate / "meshes").is_dir():
            return candidate
    return None


def _shape(obj: Box | Sphere | Cylinder | Plane) -> coal.CollisionGeometry:
    if isinstance(obj, Box):
        return coal.Box(*obj.size)
    if isinstance(obj, Sphere):
        return coal.Sphere(obj.radius)
    if isinstance(obj, Cylinder):
        return coal.Cylinder(obj.radius, obj.length)
    return coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)


class CoalOracle:
    """Signed distances of the model's entries (self pairs, then scene capsule x object) by coal."""

    def __init__(self, model: CollisionModel, kin: Kinematics, scene: Scene) -> None:
        self.model, self.kin = model, kin
        self.geom = model.geometry_model(kin.model)
        self.gdata = pin.GeometryData(self.geom)
        self.data = kin.model.createData()
        self.objects = [(_shape(o), coal.Transform3s(o.pose.rotation(), np.array(o.pose.xyz)))
                        for o in scene.enabled()]
        self.request = coal.DistanceRequest()

    def distances(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        pin.computeDistances(self.kin.model, self.data, self.geom, self.gdata, q)
        out = [r.min_distance for r in self.gdata.distanceResults]
        for c in self.model.scene_capsules:
            placement = self.gdata.oMg[c]
            tf = coal.Transform3s(placement.rotation, placement.translation)
            shape = self.geom.geometryObjects[c].geometry
            for obj, obj_tf in self.objects:
                result = coal.DistanceResult()
                out.append(coal.distance(shape, tf, obj, obj_tf, self.request, result))
        return np.array(out)

    def min_distance(self, q: np.ndarray) -> float:
        return float(self.distances(q).min())
