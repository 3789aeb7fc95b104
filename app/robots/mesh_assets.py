"""The Gen3's visual meshes shipped with the package: Kinova's STL files, decimated for the browser.

`GEN3_MESH_DIR` holds one binary STL per link (in each link's own frame, metres), reduced from Kinova's
description (`shared/assets/gen3/meshes`, BSD-3-Clause: `assets/gen3/LICENSE` travels with them) by quadric
decimation (fast-simplification) to about `FACES_PER_LINK` triangles each, so the whole arm is a small part of
Kinova's meshes' size on the console's wire. The bracelet is the one without the vision module.

Regenerate with `python -m app.robots.mesh_assets ../shared/assets/gen3/meshes` (needs fast-simplification).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Final

import numpy as np

from app.core.atomic import write_bytes_atomic
from app.robots import gen3

GEN3_ASSET_DIR: Final = Path(__file__).resolve().parent / "assets" / "gen3"
GEN3_MESH_DIR: Final = GEN3_ASSET_DIR / "meshes"

#: The link each shipped mesh belongs to, base to bracelet, and the source file it is reduced from.
SOURCES: Final = {link: f"{link}.stl" for link in gen3.LINKS[:-2]} | {"bracelet_link": "bracelet_no_vision_link.stl"}
FACES_PER_LINK: Final = 2500


def mesh_path(link: str) -> Path:
    """The shipped mesh of `link` (a `gen3.LINKS` name other than the tool frame)."""
    if link not in SOURCES:
        raise KeyError(f"no mesh for {link!r}; links with meshes: {', '.join(SOURCES)}")
    return GEN3_MESH_DIR / f"{link}.stl"


def reduce_meshes(source_dir: Path, target_dir: Path = GEN3_MESH_DIR, faces: int = FACES_PER_LINK,
                  sources: Mapping[str, str] = SOURCES) -> dict[str, int]:
    """Decimate the meshes `sources` names (output stem -> file in `source_dir`; by default Kinova's, one per
    link) into `target_dir` as `<stem>.stl` (binary STL) of about `faces` triangles; returns faces per stem."""
    import fast_simplification  # the optional `meshes` extra: only regenerating needs it
    import trimesh

    target_dir.mkdir(parents=True, exist_ok=True)
    out = {}
    for link, name in sources.items():
        mesh = trimesh.load(source_dir / name, force="mesh")
        reduction = max(0.0, 1.0 - faces / len(mesh.faces))
        points, tris = fast_simplification.simplify(np.asarray(mesh.vertices, dtype=np.float32),
                                                    np.asarray(mesh.faces), target_reduction=reduction)
        reduced = trimesh.Trimesh(points, tris, process=True)
        write_bytes_atomic(target_dir / f"{link}.stl", reduced.export(file_type="stl"), overwrite=True)
        out[link] = len(reduced.faces)
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not Path(args[0]).is_dir():
        print("usage: python -m app.robots.mesh_assets SOURCE_MESH_DIR (Kinova's STL files)", file=sys.stderr)
        return 2
    for link, n in reduce_meshes(Path(args[0])).items():
        print(f"{link}: {n} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
