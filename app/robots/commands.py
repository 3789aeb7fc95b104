"""`embody robot ...`: inspect and regenerate robot descriptions."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    robot = subparsers.add_parser("robot", help="robot descriptions")
    sub = robot.add_subparsers(dest="robot_command", metavar="ACTION", required=True)
    urdf = sub.add_parser("urdf", help="regenerate models/gen3.urdf from app/robots/gen3.py")
    urdf.add_argument("--out", default=None, help="write here instead of models/gen3.urdf")
    urdf.set_defaults(func=_urdf)
    info = sub.add_parser("info", help="print a robot description")
    info.add_argument("--robot", default="gen3")
    info.set_defaults(func=_info)


def _urdf(args: argparse.Namespace) -> int:
    from app.robots.urdf_builder import main

    return main([args.out] if args.out else [])


def _info(args: argparse.Namespace) -> int:
    import math

    from app.robots.description import get_robot

    d = get_robot(args.robot)
    print(f"{d.name}: {d.dof} joints, URDF {d.urdf_path}, tool frame {d.tool_frame}")
    for i, name in enumerate(d.joint_names):
        lo, hi = d.training_ranges[i]
        print(f"  {name}: limits [{math.degrees(d.lower[i]):.1f}, {math.degrees(d.upper[i]):.1f}] deg, "
              f"v {math.degrees(d.velocity_limits[i]):.1f} deg/s, "
              f"training [{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg")
    return 0
