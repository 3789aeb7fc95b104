"""One Gen3 description with Kinova's meshes: Pinocchio, yourdfpy (viser) and MuJoCo load the same URDF, the
reduced meshes ship with their licence and stay small, and the primitive drawing is generated beside it."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import trimesh
import yourdfpy

from app.core.paths import shipped_urdf_dir
from app.robots import gen3 as table
from app.robots.mesh_assets import GEN3_ASSET_DIR, GEN3_MESH_DIR, SOURCES, main, mesh_path
from app.robots.urdf_builder import build_gen3_urdf

#: The whole arm's visual geometry on the console's wire (viser sends each mesh as GLB): the issue's target.
WIRE_BUDGET_BYTES = 1_500_000


def test_the_shipped_urdfs_are_the_generated_ones(gen3):
    assert gen3.urdf_path.read_text() == build_gen3_urdf("mesh"), "regenerate with `embody robot urdf`"
    assert gen3.primitive_urdf_path is not None
    assert gen3.primitive_urdf_path.read_text() == build_gen3_urdf("primitive")
    assert gen3.visual_urdf("primitive") == shipped_urdf_dir() / "gen3_primitive.urdf"
    assert gen3.visual_urdf("mesh") == gen3.urdf_path
    with pytest.raises(ValueError, match="unknown visual"):
        build_gen3_urdf("wireframe")


def test_every_link_has_its_reduced_mesh_and_the_licence_travels_with_them():
    assert (GEN3_ASSET_DIR / "LICENSE").read_text().startswith("Copyright (c) 2018, Kinova inc.")
    assert sorted(p.name for p in GEN3_MESH_DIR.glob("*.stl")) == sorted(f"{link}.stl" for link in SOURCES)
    assert set(SOURCES) == set(table.LINKS[:-1])
    with pytest.raises(KeyError, match="no mesh"):
        mesh_path("end_effector_link")


def test_the_arm_is_small_on_the_wire_and_still_kinovas_shape():
    glb_bytes = 0
    for link in SOURCES:
        mesh = trimesh.load(mesh_path(link), force="mesh")
        assert 1000 <= len(mesh.faces) <= 5000, link
        glb_bytes += len(mesh.export(file_type="glb"))
        assert np.all(mesh.extents > 0.05) and np.all(mesh.extents < 0.4), link
    assert glb_bytes < WIRE_BUDGET_BYTES / 3, glb_bytes  # three arms in the scene: measured, command, raw


@pytest.mark.parametrize("link", ["base_link", "half_arm_1_link", "bracelet_link"])
def test_reduced_meshes_keep_kinovas_bounds(link, shared_data):
    source = shared_data.parent / "assets" / "gen3" / "meshes" / SOURCES[link]
    original, reduced = trimesh.load(source, force="mesh"), trimesh.load(mesh_path(link), force="mesh")
    assert np.max(np.abs(original.bounds - reduced.bounds)) < 0.003
    assert len(reduced.faces) < 0.7 * len(original.faces)


def test_pinocchio_yourdfpy_and_mujoco_load_the_same_description(gen3, kin, rng):
    urdf = str(gen3.urdf_path)
    model = pin.buildModelFromUrdf(urdf)
    visuals = pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.VISUAL, package_dirs=[str(shipped_urdf_dir())])
    meshes = [g for g in visuals.geometryObjects if g.meshPath.endswith(".stl")]
    assert len(meshes) == len(SOURCES)
    scene = yourdfpy.URDF.load(urdf, load_meshes=True, build_scene_graph=True)
    faces = sum(len(g.faces) for g in scene.scene.geometry.values() if hasattr(g, "faces"))
    assert faces > 8 * 1000  # the meshes, not empty placeholders
    m = mujoco.MjModel.from_xml_path(urdf)
    assert m.nmesh == len(SOURCES) and m.njnt == 7
    d = mujoco.MjData(m)
    bracelet = m.body("bracelet_link").id
    lo, hi = gen3.limits()
    pin_data = model.createData()
    frame = model.getFrameId("bracelet_link")
    for _ in range(100):
        q = rng.uniform(lo, hi)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pin.framesForwardKinematics(model, pin_data, q)
        assert np.allclose(d.xpos[bracelet], pin_data.oMf[frame].translation, atol=1e-9)
        assert np.allclose(d.xmat[bracelet].reshape(3, 3), pin_data.oMf[frame].rotation, atol=1e-9)
    assert m.body("half_arm_1_link").mass[0] == pytest.approx(1.1636)


def test_mesh_reduction_needs_a_source_folder(capsys, tmp_path):
    assert main([str(tmp_path / "nowhere")]) == 2
    assert capsys.readouterr().err.strip().startswith("usage: python -m app.robots.mesh_assets")
