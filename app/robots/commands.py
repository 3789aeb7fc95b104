"""`embody robot ...`: inspect and regenerate robot descriptions."""

from __future__ import annotations

import argparse

from app.core.lazy import lazy


def register(subparsers: argparse._SubParsersAction) -> None:
    robot = subparsers.add_parser("robot", help="robot descriptions")
    sub = robot.add_subparsers(dest="robot_command", metavar="ACTION", required=True)
    urdf = sub.add_parser("urdf", help="regenerate models/gen3.urdf (meshes) and models/gen3_primitive.urdf from "
                          "app/robots/gen3.py")
    urdf.add_argument("--out", default=None, help="write both into this folder instead of models/")
    urdf.set_defaults(func=lazy("app.robots.urdf_builder:cli_main"))
    info = sub.add_parser("info", help="print a robot description")
    info.add_argument("--robot", default="gen3")
    info.set_defaults(func=lazy("app.robots.info:cli_main"))
