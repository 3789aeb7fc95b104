"""An independent evaluation of the collision model for the tests: Pinocchio's forward kinematics and coal's
distances on the same capsules (`CollisionModel.geometry_model`), the same hulls (coal's own convex hulls of
the stored vertices) and the same workcell objects, nothing of `app.robots.collision_kernel` in the path. A
scene entry is the larger of its capsule's and its hull's distance, as the model defines it: each is a lower
bound on the distance of the mesh vertices inside the capsule."""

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


def _convex(vertices: np.ndarray) -> coal.ConvexBase | None:
    """coal's convex hull of the points (None: too few for a solid)."""
    if len(vertices) < 4:
        return None
    points = coal.StdVec_Vec3s()
    for p in np.asarray(vertices, dtype=float):
        points.append(p)
    return coal.Convex.convexHull(points, False, None)


class CoalOracle:
    """Signed distances of the model's entries (self pairs, then scene capsule x object) by coal."""

    def __init__(self, model: CollisionModel, kin: Kinematics, scene: Scene) -> None:
        self.model, self.kin = model, kin
        self.geom = model.geometry_model(kin.model)
        self.gdata = pin.GeometryData(self.geom)
        self.data = kin.model.createData()
        self.objects = [(_shape(o), coal.Transform3s(o.pose.rotation(), np.array(o.pose.xyz)))
                        for o in scene.enabled()]
        self.hulls = [_convex(h) for h in (model.hulls or [np.zeros((0, 3))] * len(model.capsules))]
        self.request = coal.DistanceRequest()

    def distances(self, q: np.ndarray, hulls: bool = True) -> np.ndarray:
        """Every entry's distance at `q` (`hulls=False`: the scene entries by their capsules alone)."""
        q = np.asarray(q, dtype=float)
        pin.computeDistances(self.kin.model, self.data, self.geom, self.gdata, q)
        out = [r.min_distance for r in self.gdata.distanceResults]
        for c in self.model.scene_capsules:
            placement = self.gdata.oMg[c]
            tf = coal.Transform3s(placement.rotation, placement.translation)
            shape = self.geom.geometryObjects[c].geometry
            joint = self.data.oMi[self.model.capsules[c].joint]
            hull_tf = coal.Transform3s(joint.rotation, joint.translation)
            for obj, obj_tf in self.objects:
                d = coal.distance(shape, tf, obj, obj_tf, self.request, coal.DistanceResult())
                if hulls and self.hulls[c] is not None:
                    d = max(d, coal.distance(self.hulls[c], hull_tf, obj, obj_tf, self.request, coal.DistanceResult()))
                out.append(d)
        return np.array(out)

    def min_distance(self, q: np.ndarray) -> float:
        return float(self.distances(q).min())
