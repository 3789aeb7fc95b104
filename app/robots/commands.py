"""`embody robot ...`: inspect and regenerate robot descriptions; stand in for a real arm on ROS 2."""

from __future__ import annotations

import argparse

from app.core.config import Settings
from app.core.lazy import lazy
from app.core.settings_args import add_settings_arguments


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
    ros2 = sub.add_parser("ros2", help="stand in for a real Gen3 on ROS 2: embody's simulated arm on ros2_kortex's "
                          "topics, for `embody serve --driver ros2` (docs/real_arm.md)")
    ros2.add_argument("--physics", choices=("mujoco", "kinematic"), default="mujoco",
                      help="the simulated arm: mujoco (MujocoGen3: mass, servos, gravity) or kinematic (SimGen3)")
    ros2.add_argument("--update-rate-hz", type=_rate, default=1000.0,
                      help="Hz: how often it samples the trajectory for the arm (ros2_control's 1000)")
    ros2.add_argument("--state-rate-hz", type=_state_rate, default=1000.0,
                      help="Hz: /joint_states, 100-1000, a whole fraction of the update rate (default 1000)")
    ros2.add_argument("--control-rate-hz", type=_rate, default=1000.0,
                      help="Hz: the simulated arm's own loop (default 1000)")
    ros2.add_argument("--duration", type=_rate, default=None, help="s: stop after this long (default: on Ctrl-C)")
    ros2.add_argument("--receipts", default=None, metavar="FILE",
                      help="at the end write each command's writer timestamp and arrival time here (JSON)")
    add_settings_arguments(ros2, Settings, only=lambda name: name in _STAND_IN_SETTINGS)
    ros2.set_defaults(func=lazy("app.robots.ros2_standin:cli_main"))


#: The `Settings` fields the stand-in takes (the arm's side of the link: where it is on the graph).
_STAND_IN_SETTINGS = ("ros2_domain_id", "ros2_namespace", "ros2_command_topic", "ros2_state_topic",
                      "ros2_joint_prefix", "ros2_loopback")


def _state_rate(text: str) -> float:
    value = float(text)
    if not 100.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"{text} Hz is outside 100-1000 Hz")
    return value


def _rate(text: str) -> float:
    """A positive number (argparse turns the ValueError into one line and exit 2)."""
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise ValueError(text)
    return value
