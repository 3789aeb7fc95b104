"""`embody robot urdf` and `embody robot info` through `embody`'s own parser."""

from __future__ import annotations

import math

from app.cli import main
from app.robots.description import get_robot


def test_robot_urdf_regenerates_the_shipped_file_byte_for_byte(tmp_path, gen3):
    out = tmp_path / "gen3.urdf"
    assert main(["robot", "urdf", "--out", str(out)]) == 0
    assert out.read_bytes() == gen3.urdf_path.read_bytes()


def test_robot_info_prints_every_joint_with_its_limits(capsys):
    assert main(["robot", "info", "--robot", "panda"]) == 0
    lines = capsys.readouterr().out.splitlines()
    desc = get_robot("panda")
    assert lines[0].startswith(f"panda: 7 joints, URDF {desc.urdf_path}, tool frame {desc.tool_frame}")
    assert len(lines) == 8
    for line, name, lo, hi in zip(lines[1:], desc.joint_names, desc.lower, desc.upper, strict=True):
        assert line.startswith(f"  {name}: limits [{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg"), line
