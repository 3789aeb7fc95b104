"""The collision model: capsules that contain Kinova's meshes, the SRDF's pairs, and the compiled distances
against coal's on the same shapes (an independent forward kinematics and distance code)."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from app.robots import collision_kernel as ck
from app.robots import gen3
from app.robots.collision import (
    GEN3_HULLS_PATH,
    fit_gen3,
    fit_gen3_hulls,
    inside_capsule,
    load_gen3_hulls,
    load_stl,
    srdf_disabled,
)
from app.robots.collision import main as collision_main
from app.robots.collision_guard import make_guard
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics
from app.robots.workcell import Box, Cylinder, Plane, Pose, Scene, Sphere, default_scene
from tests.hypothesis_profiles import examples
from tests.robots.collision_oracle import CoalOracle, gen3_assets

GEN3 = get_robot("gen3")
MODEL = get_robot("gen3").collision
KIN = Kinematics(GEN3)
LOWER, UPPER = GEN3.limits()
ASSETS = gen3_assets()
needs_assets = pytest.mark.skipif(ASSETS is None, reason="Kinova's meshes (shared/assets/gen3) are not here")

#: a scene with one object of every shape, placed where the arm passes
EVERY_SHAPE = Scene(objects=[
    Box(name="table", shape="box", size=(1.4, 1.4, 0.04), pose=Pose(xyz=(0.0, 0.0, -0.02))),
    Box(name="tilted", shape="box", size=(0.2, 0.1, 0.3), pose=Pose(xyz=(0.4, 0.2, 0.4), rpy=(0.3, -0.5, 1.0))),
    Sphere(name="ball", shape="sphere", radius=0.08, pose=Pose(xyz=(0.3, -0.3, 0.5))),
    Cylinder(name="post", shape="cylinder", radius=0.05, length=0.6, pose=Pose(xyz=(-0.3, 0.4, 0.3),
                                                                               rpy=(0.2, 0.1, 0.0))),
    Plane(name="wall", shape="plane", pose=Pose(xyz=(-0.6, 0.0, 0.0), rpy=(0.0, -1.5707963, 0.0))),
])


@needs_assets
def test_every_mesh_vertex_lies_inside_its_links_capsules():
    for link in gen3.LINKS[:-1]:
        stem = "bracelet_no_vision_link" if link == "bracelet_link" else link
        v = load_stl(ASSETS / "meshes" / f"{stem}.stl")
        inside = np.zeros(len(v), dtype=bool)
        for c in MODEL.capsules:
            if c.link != link:
                continue
            a, b = np.array(c.a), np.array(c.b)
            ab = b - a
            t = np.clip((v - a) @ ab / max(ab @ ab, 1e-18), 0.0, 1.0)
            inside |= np.linalg.norm(v - (a + np.outer(t, ab)), axis=1) <= c.radius
        assert inside.all(), f"{link}: {np.count_nonzero(~inside)} vertices outside"


@needs_assets
def test_the_table_is_what_the_fit_gives():
    fitted = fit_gen3(ASSETS / "meshes")
    assert [(r[0], r[1], r[2], r[3]) for r in fitted] == [tuple(r) for r in gen3.COLLISION_CAPSULES]


@needs_assets
def test_the_stored_hulls_are_what_the_fit_gives():
    fitted = fit_gen3_hulls(ASSETS / "meshes")
    stored = load_gen3_hulls()
    assert [link for link, _ in fitted] == [c.link for c in MODEL.capsules]
    for (_link, vertices), hull in zip(fitted, stored, strict=True):
        np.testing.assert_array_equal(np.array(vertices), hull)


@needs_assets
def test_the_generator_writes_the_tracked_hull_file_and_refuses_bad_usage(tmp_path, capsys):
    out = tmp_path / "hulls.json"
    assert collision_main([str(ASSETS / "meshes"), "--hulls", str(out)]) == 0
    assert out.read_bytes() == GEN3_HULLS_PATH.read_bytes()
    assert collision_main([str(ASSETS / "meshes"), "--hull", str(out)]) == 2
    assert collision_main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("usage: python -m app.robots.collision") for line in err)


@needs_assets
def test_every_mesh_vertex_lies_inside_the_hull_of_a_capsule_that_holds_it():
    """Each capsule's hull is the scene's shape for the vertices inside that capsule: every vertex of a link
    lies inside one of its capsules and inside that capsule's hull (to the stored rounding), and every hull
    vertex lies inside its capsule (the hull never reaches past the capsule)."""
    for link in gen3.LINKS[:-1]:
        stem = "bracelet_no_vision_link" if link == "bracelet_link" else link
        v = load_stl(ASSETS / "meshes" / f"{stem}.stl")
        covered = np.zeros(len(v), dtype=bool)
        for c, hull in zip(MODEL.capsules, MODEL.hulls, strict=True):
            if c.link != link:
                continue
            held = inside_capsule(v, c.a, c.b, c.radius)
            faces = ConvexHull(hull).equations  # n . x + offset <= 0 inside
            margin = (v[held] @ faces[:, :3].T + faces[:, 3]).max(axis=1)
            assert margin.max() <= ck.HULL_MARGIN, (link, margin.max())
            assert inside_capsule(hull, c.a, c.b, c.radius + 2e-5).all()
            covered |= held
        assert covered.all(), link


@needs_assets
def test_checked_pairs_are_the_srdfs_enabled_ones():
    disabled = srdf_disabled(ASSETS / "gen3.srdf")
    enabled = {frozenset(p) for p in combinations(gen3.LINKS[:-1], 2)} - disabled
    assert enabled == {frozenset(p) for p in gen3.COLLISION_PAIRS}
    assert len(gen3.COLLISION_PAIRS) == 7


def test_capsule_pairs_cover_exactly_the_link_pairs():
    wanted = {frozenset(p) for p in gen3.COLLISION_PAIRS}
    for i, j in MODEL.pairs:
        assert frozenset((MODEL.capsules[i].link, MODEL.capsules[j].link)) in wanted
    covered = {frozenset((MODEL.capsules[i].link, MODEL.capsules[j].link)) for i, j in MODEL.pairs}
    assert covered == wanted
    assert all(MODEL.capsules[c].link != "base_link" for c in MODEL.scene_capsules)


@pytest.mark.parametrize("name", ["gen3", "panda", "xarm7"])
def test_every_description_carries_its_collision_model_and_the_guard_checks_that_one(name):
    desc = get_robot(name)
    model = desc.collision
    assert model.robot == name and model.link_pairs and model.pairs
    assert len(model.hulls) == len(model.capsules)
    for c, hull in zip(model.capsules, model.hulls, strict=True):
        assert len(hull) >= 4 and inside_capsule(hull, c.a, c.b, c.radius + 2e-5).all()
    assert make_guard(desc).model is model


@pytest.mark.parametrize("name", ["panda", "xarm7"])
def test_other_arms_get_capsules_from_their_urdf_collision_meshes(name):
    model = get_robot(name).collision
    assert len(model.capsules) >= 7 and model.pairs and model.scene_capsules
    links = {c.link for c in model.capsules}
    for a, b in model.link_pairs:
        assert a in links and b in links
    guard = make_guard(get_robot(name))
    d = guard.distances(np.array(get_robot(name).home))
    assert np.all(np.isfinite(d))


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(LOWER, UPPER)


def _hull_world(q: np.ndarray, c: int) -> np.ndarray:
    KIN.tool_pose(q)  # forward kinematics into KIN.data
    joint = KIN.data.oMi[MODEL.capsules[c].joint]
    return MODEL.hulls[c] @ joint.rotation.T + joint.translation


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_compiled_distances_equal_coals_on_the_same_shapes(seed):
    rng = np.random.default_rng(seed)
    guard = make_guard(GEN3, EVERY_SHAPE)
    oracle = CoalOracle(MODEL, KIN, EVERY_SHAPE)
    k = len(MODEL.pairs)
    names = [o.name for o in EVERY_SHAPE.enabled()]
    for _ in range(5):
        q = _random_q(rng)
        ours, theirs, capsules_only = guard.distances(q), oracle.distances(q), oracle.distances(q, hulls=False)
        assert ours.shape == theirs.shape
        apart = theirs > 0.0
        near = apart & (theirs < ck.FAR)
        # self pairs, capsule against capsule: exact (or within the search tolerance, always from below) where
        # it matters, a lower bound when far; overlapping (coal's penetration depth): ours says contact too
        s_apart, s_near = apart[:k], near[:k]
        assert np.all(ours[:k][s_apart] <= theirs[:k][s_apart] + 1e-7)
        assert np.all(ours[:k][s_near] >= theirs[:k][s_near] - 2e-5 - 1e-7)
        assert np.all(ours[:k][s_apart & ~s_near] >= ck.FAR - 2e-5 - 1e-7)
        assert np.all(ours[~apart] <= 1e-7)
        # scene entries: a lower bound on the larger of the capsule's and the hull's distance, never looser
        # than the capsule's alone; exact for the plane, and for the table where the hull is over its top
        assert np.all(ours[k:][apart[k:]] <= theirs[k:][apart[k:]] + 1e-7)
        c_near = capsules_only[k:] < ck.FAR
        assert np.all(ours[k:][c_near] >= capsules_only[k:][c_near] - 2e-5 - 1e-7)
        for e, (c, name) in enumerate((c, n) for c in MODEL.scene_capsules for n in names):
            if not (near[k + e] and theirs[k + e] < ck.HULL_NEAR):
                continue
            over_table = name == "table" and np.all(np.abs(_hull_world(q, c)[:, :2]) < 0.7)
            if name == "wall" or over_table:
                assert ours[k + e] == pytest.approx(theirs[k + e], abs=2e-5), (name, c)


def test_the_hull_bound_is_close_to_coals_hull_distance_for_every_shape():
    """The directions tried (the object's axes, then toward the object's nearest point) make the hull's bound
    nearly exact: within a few millimetres of coal's convex-hull distance on average for a tilted box, a
    sphere and a cylinder, exact for the plane and the table under the arm."""
    guard = make_guard(GEN3, EVERY_SHAPE)
    oracle = CoalOracle(MODEL, KIN, EVERY_SHAPE)
    k = len(MODEL.pairs)
    names = [o.name for o in EVERY_SHAPE.enabled()]
    gaps: dict[str, list[float]] = {n: [] for n in names}
    rng = np.random.default_rng(1)
    for _ in range(400):
        q = _random_q(rng)
        ours, theirs = guard.distances(q), oracle.distances(q)
        for e, name in enumerate(n for _c in MODEL.scene_capsules for n in names):
            if 0.0 < theirs[k + e] < ck.HULL_NEAR:
                gaps[name].append(theirs[k + e] - ours[k + e])
    for name in ("tilted", "ball", "post"):
        assert len(gaps[name]) >= 20 and min(gaps[name]) >= -1e-7
        assert np.mean(gaps[name]) < 0.003, (name, np.mean(gaps[name]))
    for name in ("table", "wall"):
        assert np.percentile(gaps[name], 90) < 1e-4, name


def test_the_hulls_are_tighter_than_the_capsules_where_it_matters():
    """Shoulder extension with the elbow down (a demonstration's pose): the capsules come 6.5 mm into the table,
    the hulls stay 1.82 cm above it, which is Kinova's meshes' own distance."""
    q = np.radians([15.0, 120.0, 60.0, -105.0, -45.0, -30.0, 0.0])
    guard = make_guard(GEN3)
    d = dict(zip(guard.entries, guard.distances(q), strict=True))
    oracle = CoalOracle(MODEL, KIN, default_scene())
    capsules = dict(zip(guard.entries, oracle.distances(q, hulls=False), strict=True))
    assert capsules[("half_arm_2_link", "table")] < 0.0
    assert min(v for (a, b), v in d.items() if b == "table") == pytest.approx(0.0182, abs=5e-4)


def test_condition_number_is_the_translational_jacobians():
    import pinocchio as pin

    guard = make_guard(GEN3)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = _random_q(rng)
        jac = pin.computeFrameJacobian(KIN.model, KIN.data, q, KIN.tool_id, pin.LOCAL_WORLD_ALIGNED)
        assert guard.condition_number(q) == pytest.approx(np.linalg.cond(jac[:3]), rel=1e-8)
    assert guard.condition_number(np.zeros(7)) == np.inf  # straight up: the tool cannot move vertically


@given(st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12))
def test_segment_distance_is_the_minimum_over_both_segments(xs):
    s, t = np.array(xs[:6]), np.array(xs[6:])
    u = np.linspace(0.0, 1.0, 201)
    ps = s[:3] + np.outer(u, s[3:] - s[:3])
    pt = t[:3] + np.outer(u, t[3:] - t[:3])
    brute = np.min(np.linalg.norm(ps[:, None, :] - pt[None, :, :], axis=2))
    d = ck.segment_distance(s, t)
    assert d <= brute + 1e-9
    assert d >= brute - 0.02  # the grid's own resolution


def test_default_scene_table_top_is_the_mounting_plane_and_reaches_0_6_m():
    table = default_scene().objects[0]
    assert isinstance(table, Box)
    assert table.pose.xyz[2] + table.size[2] / 2 == pytest.approx(0.0)
    assert table.size[0] / 2 >= 0.6 and table.size[1] / 2 >= 0.6
    assert {o.name for o in default_scene().objects} == {"table", "operator"}
