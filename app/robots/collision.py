"""The arm's collision model: capsules fitted to each link's geometry, each with the convex hull of the mesh
vertices it contains, and the link pairs worth checking. Every `RobotDescription` carries its model
(`RobotDescription.collision`, built here).

A capsule is a segment `a -> b` in the frame of the joint that carries the link (joint 0: the fixed base) and a
radius: the set of points within `radius` of the segment. Every capsule is fitted to contain all vertices of
the link's mesh (`fit_capsules`), so a distance between capsules never exceeds the distance between the meshes:
a positive capsule distance is a proof of no contact. A capsule is convex, so the hull of the vertices inside
it lies inside it too: the hull is the tighter shape (a capsule overshoots a housing's flat end by up to its
radius), used against the workcell; self pairs stay capsule against capsule.

- Gen3: the capsules are a table in `app.robots.gen3` (`COLLISION_CAPSULES`), fitted to Kinova's meshes by
  `python -m app.robots.collision <mesh folder>` (which prints the table); the hulls are
  `assets/gen3/collision_hulls.json` beside the meshes' licence (`... <mesh folder> --hulls FILE` writes it). A
  test refits both and checks that every mesh vertex lies inside. The checked pairs are the link pairs Kinova's
  SRDF leaves enabled (`gen3.COLLISION_PAIRS`: 7 of the 28).
- Panda, xArm7: capsules and hulls fitted at load time to the meshes of their URDFs' `<collision>` elements
  (`pin.buildGeomFromUrdf`), pairs: every link pair their SRDF does not disable.

`CollisionModel.packed()` gives the flat arrays `app.robots.collision_kernel` works on; `geometry_model()` the
same capsules as a Pinocchio/coal `GeometryModel` (an independent evaluation of the same shapes, for tests and
for anyone who wants coal's distances).
"""

from __future__ import annotations

import json
import math
import struct
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull, QhullError

from app.core.atomic import write_bytes_atomic
from app.core.errors import EmbodyError
from app.robots import gen3
from app.robots.urdf_model import reduced_model

#: The Gen3 hulls, one per row of `gen3.COLLISION_CAPSULES` (generated: module doc).
GEN3_HULLS_PATH = Path(__file__).resolve().parent / "assets" / "gen3" / "collision_hulls.json"
#: m; the hulls' vertices are stored rounded to this (the kernel subtracts its `HULL_MARGIN` for it)
HULL_ROUNDING = 1e-5


@dataclass(frozen=True)
class Capsule:
    """Points within `radius` (m) of the segment `a -> b` (m, in the frame of joint `joint`; 0: the base)."""

    link: str
    joint: int
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class CollisionModel:
    """The capsules of one arm, the capsule pairs checked against each other, the capsules checked against the
    scene (every capsule of a moving link: the base stands on its mounting and is not), and per capsule the
    vertices (k, 3) of the hull of the mesh vertices inside it (in the same frame; (0, 3): none)."""

    robot: str
    capsules: tuple[Capsule, ...]
    link_pairs: tuple[tuple[str, str], ...]  # the self-collision pairs, by link name
    pairs: tuple[tuple[int, int], ...]  # capsule index pairs for `link_pairs`
    scene_capsules: tuple[int, ...]  # capsule indices checked against the workcell
    parents: tuple[int, ...]  # parent joint of joints 1..n (index into 0..n)
    placements: np.ndarray  # (n, 4, 4) each joint's placement in its parent joint's frame
    hulls: tuple[np.ndarray, ...] = field(default=(), compare=False)  # per capsule, or () for none at all

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(c.link for c in self.capsules))

    def packed(self) -> tuple[np.ndarray, ...]:
        """In `app.robots.collision_kernel`'s argument order: chain (n, 13): [parent, R row-major (9), p (3)]
        per joint; capsules (m, 8): [joint, a, b, radius]; hull vertices (h, 3); hull ranges (m, 2) int64:
        [start, count] per capsule; pairs (k, 2) int64; scene capsules (s,) int64; reach (m, n+1): for capsule c
        and joint j, a bound on the distance from joint j's axis to any point of c (0 where j does not move
        c)."""
        n = len(self.parents)
        chain = np.zeros((n, 13))
        for i in range(n):
            chain[i, 0] = self.parents[i]
            chain[i, 1:10] = self.placements[i, :3, :3].reshape(9)
            chain[i, 10:13] = self.placements[i, :3, 3]
        caps = np.array([[c.joint, *c.a, *c.b, c.radius] for c in self.capsules], dtype=float).reshape(-1, 8)
        pairs = np.array(self.pairs, dtype=np.int64).reshape(-1, 2)
        scene = np.array(self.scene_capsules, dtype=np.int64)
        hulls = self.hulls or tuple(np.zeros((0, 3)) for _ in self.capsules)
        counts = np.array([len(h) for h in hulls], dtype=np.int64)
        ranges = np.ascontiguousarray(np.column_stack([np.cumsum(counts) - counts, counts]), dtype=np.int64)
        vertices = np.ascontiguousarray(np.concatenate([np.zeros((0, 3)), *hulls]), dtype=float)
        return chain, caps, vertices, ranges, pairs, scene, self.reach_bounds()

    def reach_bounds(self) -> np.ndarray:
        """(m, n+1): capsule c's points lie within `reach[c, j]` of joint j's origin (so of its axis) whatever
        the configuration, when joint j is one of the joints that carries c (triangle inequality along the
        chain); 0 otherwise. A joint step `dq` moves any point of c by at most `sum_j |dq_j| reach[c, j]`."""
        n = len(self.parents)
        out = np.zeros((len(self.capsules), n + 1))
        offsets = np.linalg.norm(self.placements[:, :3, 3], axis=1)  # joint i+1's origin from its parent's
        for c, cap in enumerate(self.capsules):
            far = max(float(np.linalg.norm(cap.a)), float(np.linalg.norm(cap.b))) + cap.radius
            joint, length = cap.joint, far
            while joint > 0:  # joint `joint` (1-based) carries the capsule; so do its ancestors
                out[c, joint] = length
                length += offsets[joint - 1]
                joint = self.parents[joint - 1]
        return out

    def geometry_model(self, model: pin.Model) -> pin.GeometryModel:
        """The capsules as a coal `GeometryModel` on `model` (the description's reduced Pinocchio model), with
        the checked pairs registered (object names: `<link>#<k>`)."""
        geom = pin.GeometryModel()
        for k, cap in enumerate(self.capsules):
            a, b = np.array(cap.a), np.array(cap.b)
            length = float(np.linalg.norm(b - a))
            placement = pin.SE3(_rotation_z_to(b - a), (a + b) / 2.0)
            obj = pin.GeometryObject(f"{cap.link}#{k}", cap.joint, placement, coal.Capsule(cap.radius, length))
            if hasattr(obj, "parentFrame"):
                obj.parentFrame = 0
            geom.addGeometryObject(obj)
        for i, j in self.pairs:
            geom.addCollisionPair(pin.CollisionPair(i, j))
        return geom


def _rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis points along `direction` (coal's capsule lies along its z axis)."""
    norm = float(np.linalg.norm(direction))
    if norm < 1e-12:
        return np.eye(3)
    z = direction / norm
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


# -- fitting -----------------------------------------------------------------------------------------------------
def load_stl(path: Path) -> np.ndarray:
    """The distinct vertices (k, 3) of an STL file (binary or ASCII), in the file's units."""
    data = Path(path).read_bytes()
    if len(data) >= 84:
        count = struct.unpack("<I", data[80:84])[0]
        if 84 + 50 * count == len(data):
            rows = np.frombuffer(data[84:], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
            return np.unique(rows["v"].reshape(-1, 3).astype(float), axis=0)
    vertices = [line.split()[1:4] for line in data.decode("ascii", "replace").splitlines()
                if line.strip().startswith("vertex")]
    if not vertices:
        raise EmbodyError(f"{path}: neither a binary nor an ASCII STL file")
    return np.unique(np.array(vertices, dtype=float), axis=0)


Axis = tuple[np.ndarray, np.ndarray, tuple[float, float] | None]  # point, direction, span along it (or None)


def fit_capsules(vertices: np.ndarray, axes: list[Axis]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Capsules along the candidate lines `axes` that together contain every vertex. Each vertex goes to the
    candidate nearest it (a candidate with a span `(t0, t1)`: its distance to that piece of the line, so a
    link's tube does not claim the housing past its end); each candidate's capsule takes the radius of its
    farthest vertex from the line and the shortest segment whose end caps still cover the vertices past its
    ends. Candidates no vertex is nearest to give no capsule. Returns (a, b, radius) per capsule."""
    v = np.asarray(vertices, dtype=float)
    lines = [(np.asarray(p, dtype=float), np.asarray(d, dtype=float) / np.linalg.norm(d), span) for p, d, span in axes]
    claim = []
    for p, d, span in lines:
        t = (v - p) @ d
        radial = np.linalg.norm((v - p) - np.outer(t, d), axis=1)
        if span is None:
            claim.append(radial)
        else:
            past = np.maximum(np.maximum(span[0] - t, t - span[1]), 0.0)
            claim.append(np.hypot(radial, past))
    owner = np.argmin(np.stack(claim), axis=0)
    fits = [_fit_one(v, owner == k, p, d) for k, (p, d, _span) in enumerate(lines)]
    # Each capsule contains the vertices it owns; a vertex already inside another capsule moves to that one
    # (which stays as it is) and its old owner is refitted on what it keeps, so it can only shrink.
    for _ in range(10):
        moved = False
        for k in sorted(range(len(lines)), key=lambda i: -(fits[i][2] if fits[i] else 0.0)):
            if fits[k] is None:
                continue
            mine = owner == k
            for j, other in enumerate(fits):
                if j == k or other is None:
                    continue
                inside = mine & (_segment_distances(v, other[0], other[1]) <= other[2])
                if inside.any():
                    owner[inside] = j
                    mine &= ~inside
                    moved = True
            fits[k] = _fit_one(v, mine, lines[k][0], lines[k][1])
        if not moved:
            break
    return [f for f in fits if f is not None]


def _segment_distances(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((v - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(v - (a + np.outer(t, ab)), axis=1)


def _fit_one(v: np.ndarray, mine: np.ndarray, p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                     float] | None:
    """The smallest capsule along the line (p, d) containing the vertices `v[mine]` (None: no vertex)."""
    if not mine.any():
        return None
    t = (v[mine] - p) @ d
    r_k = np.linalg.norm((v[mine] - p) - np.outer(t, d), axis=1)
    radius = float(r_k.max())
    slack = np.sqrt(np.maximum(radius**2 - r_k**2, 0.0))
    lo, hi = float(np.min(t + slack)), float(np.max(t - slack))
    lo, hi = min(lo, hi), max(lo, hi)
    return p + lo * d, p + hi * d, radius * (1.0 + 1e-9) + 1e-9  # rounding: contain, never touch


def _candidate_axes(children: list[tuple[np.ndarray, np.ndarray]]) -> list[Axis]:
    """A link's candidate capsule lines in its own frame: its joint axis (z, through the origin; claiming
    vertices up to the farthest child joint along it) and the axis of each child joint (through the child's
    origin), where an actuator's housing lies; a line that coincides with one already listed (parallel,
    within 5 mm) is listed once."""
    z = np.array([0.0, 0.0, 1.0])
    reach = [float(np.dot(origin, z)) for origin, _ in children]
    span = (min(0.0, *reach), max(0.0, *reach)) if reach else None
    axes: list[Axis] = [(np.zeros(3), z, span)]
    for origin, axis in children:
        d = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        p = np.asarray(origin, dtype=float)
        same = any(np.linalg.norm(np.cross(d, d0)) < 1e-3 and np.linalg.norm(np.cross(p - p0, d0)) < 0.005
                   for p0, d0, _ in axes)
        if not same:
            axes.append((p, d, None))
    return axes


def hull_vertices(points: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of `points` (k, 3) (all of them where the hull is flat or degenerate)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) < 5:
        return pts.copy()
    try:
        return pts[ConvexHull(pts).vertices]
    except QhullError:
        return pts.copy()


def inside_capsule(points: np.ndarray, a: Sequence[float], b: Sequence[float], radius: float) -> np.ndarray:
    """Which of `points` (k, 3) lie within `radius` of the segment `a -> b`."""
    return _segment_distances(np.asarray(points, dtype=float), np.asarray(a, float), np.asarray(b, float)) <= radius


def _gen3_mesh(mesh_dir: Path, link: str) -> np.ndarray:
    stem = "bracelet_no_vision_link" if link == "bracelet_link" else link
    return load_stl(Path(mesh_dir) / f"{stem}.stl")


def fit_gen3_hulls(mesh_dir: Path) -> list[tuple[str, list[list[float]]]]:
    """Per row of `gen3.COLLISION_CAPSULES`: the hull of the mesh vertices inside that capsule (rounded)."""
    rows = []
    for link, a, b, r in gen3.COLLISION_CAPSULES:
        v = _gen3_mesh(mesh_dir, link)
        hull = hull_vertices(v[inside_capsule(v, a, b, r)])
        hull = hull[np.lexsort((hull[:, 2], hull[:, 1], hull[:, 0]))]
        rows.append((link, [[round(float(x), 5) for x in p] for p in hull]))
    return rows


def hulls_json(rows: list[tuple[str, list[list[float]]]]) -> bytes:
    """The hull file's text (`GEN3_HULLS_PATH`): one hull per line."""
    lines = [json.dumps({"link": link, "vertices": vertices}, separators=(",", ":")) for link, vertices in rows]
    note = ("convex hulls of the mesh vertices inside each of app/robots/gen3.py's COLLISION_CAPSULES (m, in the "
            "link's frame, rounded to 1e-5 m), from Kinova's Gen3 meshes (BSD-3-Clause, see LICENSE); generated "
            "by python -m app.robots.collision <mesh folder> --hulls FILE")
    return ('{"about": ' + json.dumps(note) + ',\n"hulls": [\n' + ",\n".join(lines) + "\n]}\n").encode()


def load_gen3_hulls(path: Path = GEN3_HULLS_PATH) -> tuple[np.ndarray, ...]:
    """The stored Gen3 hulls, checked against the capsule table they belong to."""
    try:
        rows = json.loads(Path(path).read_text())["hulls"]
        hulls = tuple(np.array(row["vertices"], dtype=float).reshape(-1, 3) for row in rows)
        links = [row["link"] for row in rows]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise EmbodyError(f"{path}: not a readable collision hull file ({exc})") from None
    if links != [c[0] for c in gen3.COLLISION_CAPSULES]:
        raise EmbodyError(f"{path}: its hulls do not match gen3.COLLISION_CAPSULES; regenerate it")
    return hulls


def fit_gen3(mesh_dir: Path) -> list[tuple[str, tuple[float, ...], tuple[float, ...], float]]:
    """The Gen3 capsules fitted to Kinova's meshes in `mesh_dir` (the bracelet without the vision module)."""
    children: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for j in gen3.JOINTS:
        children.setdefault(j.parent, []).append((np.array(j.xyz), pin.rpy.rpyToMatrix(*j.rpy)[:, 2]))
    rows = []
    for link in gen3.LINKS[:-1]:
        vertices = _gen3_mesh(mesh_dir, link)
        for a, b, r in fit_capsules(vertices, _candidate_axes(children.get(link, []))):
            rows.append((link, tuple(round(float(x), 5) for x in a), tuple(round(float(x), 5) for x in b),
                         math.ceil((r + 1e-5) * 1e4) / 1e4))
    return rows


# -- pairs -------------------------------------------------------------------------------------------------------
def srdf_disabled(path: Path) -> set[frozenset[str]]:
    """The link pairs an SRDF's `<disable_collisions>` elements switch off."""
    root = ET.parse(path).getroot()
    return {frozenset((e.get("link1", ""), e.get("link2", ""))) for e in root.iter("disable_collisions")}


def _capsule_pairs(capsules: tuple[Capsule, ...], link_pairs: tuple[tuple[str, str], ...]) -> tuple[tuple[int, int],
                                                                                                     ...]:
    wanted = {frozenset(p) for p in link_pairs}
    return tuple((i, j) for i, j in combinations(range(len(capsules)), 2)
                 if frozenset((capsules[i].link, capsules[j].link)) in wanted)


def _chain(model: pin.Model, name: str) -> tuple[tuple[int, ...], np.ndarray]:
    for jid in range(1, model.njoints):
        if model.joints[jid].shortname() != "JointModelRZ" or model.joints[jid].idx_q != jid - 1:
            raise EmbodyError(f"{name}: the collision kernel handles revolute-z joints in order only")
    parents = tuple(int(model.parents[j]) for j in range(1, model.njoints))
    placements = np.stack([model.jointPlacements[j].homogeneous for j in range(1, model.njoints)])
    return parents, placements


def gen3_collision_model() -> CollisionModel:
    """The Gen3's model: `gen3.COLLISION_CAPSULES`, their stored hulls, `gen3.COLLISION_PAIRS`, on the chain of
    `gen3.JOINTS` (the table the URDF is generated from)."""
    joint_of = {"base_link": 0, **{j.child: i + 1 for i, j in enumerate(gen3.JOINTS)}}
    caps = tuple(Capsule(link, joint_of[link], a, b, r) for link, a, b, r in gen3.COLLISION_CAPSULES)
    parents = tuple(range(len(gen3.JOINTS)))
    placements = np.stack([pin.SE3(pin.rpy.rpyToMatrix(*j.rpy), np.array(j.xyz)).homogeneous for j in gen3.JOINTS])
    return CollisionModel("gen3", caps, gen3.COLLISION_PAIRS, _capsule_pairs(caps, gen3.COLLISION_PAIRS),
                          tuple(i for i, c in enumerate(caps) if c.joint > 0), parents, placements,
                          load_gen3_hulls())


def _geometry_points(geometry: object) -> np.ndarray:
    """Points whose convex hull contains a coal geometry (in its own frame): a mesh's vertices (as loaded,
    scaled), a primitive's bounding-box corners (a capsule containing them contains the primitive)."""
    if hasattr(geometry, "vertices") and hasattr(geometry, "num_vertices") and geometry.num_vertices > 0:
        return np.asarray(geometry.vertices(), dtype=float).reshape(-1, 3)
    geometry.computeLocalAABB()
    lo, hi = np.asarray(geometry.aabb_local.min_), np.asarray(geometry.aabb_local.max_)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def urdf_collision_model(name: str, urdf_path: Path, package_root: Path | None, joint_names: Sequence[str],
                         locked_joints: Mapping[str, float]) -> CollisionModel:
    """Capsules (and their hulls) fitted to the meshes of the URDF's collision elements, on the URDF's chain
    reduced to `joint_names`; pairs: the SRDF's enabled ones (`../srdf/<urdf stem>.srdf` where there is one)."""
    model = reduced_model(urdf_path, joint_names, locked_joints)
    dirs = [str(package_root), str(package_root.parent)] if package_root else []
    geom = pin.buildGeomFromUrdf(model, str(urdf_path), pin.GeometryType.COLLISION, package_dirs=dirs)
    caps: list[Capsule] = []
    hulls: list[np.ndarray] = []
    children: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for jid in range(1, model.njoints):
        m = model.jointPlacements[jid]
        children.setdefault(int(model.parents[jid]), []).append((m.translation.copy(), m.rotation[:, 2].copy()))
    for obj in geom.geometryObjects:
        link = model.frames[obj.parentFrame].name
        joint = int(obj.parentJoint)
        vertices = _geometry_points(obj.geometry)
        placed = vertices @ obj.placement.rotation.T + obj.placement.translation  # in the joint's frame
        axes = _candidate_axes(children.get(joint, []))
        for a, b, r in fit_capsules(placed, axes):
            caps.append(Capsule(link, joint, tuple(map(float, a)), tuple(map(float, b)), float(r)))
            hulls.append(hull_vertices(placed[inside_capsule(placed, a, b, r)]))
    links = tuple(dict.fromkeys(c.link for c in caps))
    srdf = Path(urdf_path).parent.parent / "srdf" / f"{Path(urdf_path).stem}.srdf"
    disabled = srdf_disabled(srdf) if srdf.is_file() else set()
    parent_link = {model.frames[o.parentFrame].name: int(o.parentJoint) for o in geom.geometryObjects}
    link_pairs = tuple((x, y) for x, y in combinations(links, 2) if frozenset((x, y)) not in disabled
                       and abs(parent_link[x] - parent_link[y]) > 1)  # adjacent links always touch
    parents, placements = _chain(model, name)
    base_joint = min(c.joint for c in caps)
    return CollisionModel(name, tuple(caps), link_pairs, _capsule_pairs(tuple(caps), link_pairs),
                          tuple(i for i, c in enumerate(caps) if c.joint > base_joint), parents, placements,
                          tuple(hulls))


def main(argv: list[str]) -> int:
    """Print the Gen3 capsule table fitted to the meshes in `argv[0]` (for `app/robots/gen3.py`); with
    `--hulls FILE`, write the hulls of the current table's capsules to FILE instead."""
    usage = "usage: python -m app.robots.collision <folder with Kinova's Gen3 STL meshes> [--hulls FILE]"
    if len(argv) not in (1, 3) or not Path(argv[0]).is_dir() or (len(argv) == 3 and argv[1] != "--hulls"):
        print(usage, file=sys.stderr)
        return 2
    if len(argv) == 3:
        write_bytes_atomic(Path(argv[2]), hulls_json(fit_gen3_hulls(Path(argv[0]))), overwrite=True)
        return 0
    print("COLLISION_CAPSULES: Final = (")
    for link, a, b, r in fit_gen3(Path(argv[0])):
        print(f"    ({link!r}, {a}, {b}, {r}),")
    print(")")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
