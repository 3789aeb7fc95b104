"""`embody robot urdf` and `embody robot info` through `embody`'s own parser."""

from __future__ import annotations

import math
import re
from pathlib import Path

from app.cli import main
from app.robots.description import get_robot


def _resolved(urdf: Path) -> str:
    """The URDF's text with each mesh filename (relative to the URDF's folder) made absolute."""
    return re.sub(r'filename="([^"]+)"', lambda m: f'filename="{(urdf.parent / m.group(1)).resolve()}"',
                  urdf.read_text())


def test_robot_urdf_regenerates_the_shipped_file(tmp_path, gen3):
    assert main(["robot", "urdf", "--out", str(tmp_path)]) == 0  # --out: the folder to write gen3.urdf into
    written = tmp_path / "gen3.urdf"
    assert 'filename="' in written.read_text()
    assert _resolved(written) == _resolved(gen3.urdf_path)  # the same robot, meshes found from either folder


def test_robot_info_prints_every_joint_with_its_limits(capsys):
    assert main(["robot", "info", "--robot", "panda"]) == 0
    lines = capsys.readouterr().out.splitlines()
    desc = get_robot("panda")
    assert lines[0].startswith(f"panda: 7 joints, URDF {desc.urdf_path}, tool frame {desc.tool_frame}")
    assert len(lines) == 8
    for line, name, lo, hi in zip(lines[1:], desc.joint_names, desc.lower, desc.upper, strict=True):
        assert line.startswith(f"  {name}: limits [{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg"), line
