"""The operator figure's meshes shipped with the package: example-robot-data's human model, decimated for the browser.

`HUMAN_MESH_DIR` holds one binary STL per mesh of `human_description` (example-robot-data, BSD-2-Clause:
`assets/human/LICENSE` travels with them), reduced by quadric decimation (fast-simplification) to about
`FACES_PER_MESH` triangles each. The figure uses its 15 meshes 23 times; whole, they were most of what a
browser's scene socket carried before the scene was interactive. The URDF is still
example-robot-data's: `HumanView` loads it and takes each mesh from here when a reduced copy exists.

Regenerate with `python -m app.console.human_meshes SOURCE_MESH_DIR` (the `human_description/meshes` folder of
example-robot-data; needs the `meshes` extra).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Final

from app.robots.mesh_assets import reduce_meshes

HUMAN_ASSET_DIR: Final = Path(__file__).resolve().parent / "assets" / "human"
HUMAN_MESH_DIR: Final = HUMAN_ASSET_DIR / "meshes"
FACES_PER_MESH: Final = 800
#: The model's meshes (file stems as example-robot-data spells them); shipped as `<stem lower-cased>.stl`.
STEMS: Final = ("abdomen_mesh", "elbow_mesh", "foot_mesh", "hand_mesh", "head_mesh", "knee_mesh", "lowerarm_mesh",
                "lowerleg_mesh", "neck_mesh", "pelvis_mesh", "shoulder_mesh", "thight_mesh", "torso_mesh",
                "upperarm_mesh", "upperleg_mesh")
SOURCES: Final = {stem: f"{stem}.STL" for stem in STEMS}


def reduced_mesh(path: Path, mesh_dir: Path = HUMAN_MESH_DIR) -> Path | None:
    """The shipped reduced copy of the model's mesh file `path`, or None when there is none."""
    candidate = mesh_dir / f"{path.stem.lower()}.stl"
    return candidate if candidate.is_file() else None


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not Path(args[0]).is_dir():
        print("usage: python -m app.console.human_meshes SOURCE_MESH_DIR (example-robot-data's "
              "human_description/meshes)", file=sys.stderr)
        return 2
    for stem, n in reduce_meshes(Path(args[0]), HUMAN_MESH_DIR, FACES_PER_MESH, SOURCES).items():
        print(f"{stem}: {n} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
