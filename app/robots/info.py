"""`embody robot info`: a robot description in words (limits, speeds, training ranges)."""

from __future__ import annotations

import argparse
import math

from app.robots.description import get_robot


def cli_main(args: argparse.Namespace) -> int:
    d = get_robot(args.robot)
    print(f"{d.name}: {d.dof} joints, URDF {d.urdf_path}, tool frame {d.tool_frame}")
    for i, name in enumerate(d.joint_names):
        lo, hi = d.training_ranges[i]
        print(f"  {name}: limits [{math.degrees(d.lower[i]):.1f}, {math.degrees(d.upper[i]):.1f}] deg, "
              f"v {math.degrees(d.velocity_limits[i]):.1f} deg/s, "
              f"training [{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg")
    return 0
