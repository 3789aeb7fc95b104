"""`embody export lerobot|ros2bag RECORDING... --out DIR`: recordings as a LeRobot dataset
(app/recording/lerobot_export.py) or as ROS 2 bags (app/recording/ros2bag_export.py).

Arguments only (so `embody --help` stays quick); the handler imports its module lazily.
"""

from __future__ import annotations

import argparse

from app.core.lazy import lazy as _lazy


def register(subparsers: argparse._SubParsersAction) -> None:
    export = subparsers.add_parser("export", help="recordings in the formats of other tools")
    formats = export.add_subparsers(dest="export_command", metavar="FORMAT", required=True)
    lerobot = formats.add_parser(
        "lerobot", help="teleoperation and demonstration recordings as one LeRobot v3.0 dataset",
        description="Write recordings as one LeRobot dataset (format v3.0), one episode per recording, resampled "
                    "at --fps. Exit status 0 when written, 2 when a recording or the output folder is refused "
                    "(nothing is written then).")
    lerobot.add_argument("recordings", nargs="+", metavar="RECORDING",
                         help="a recording's id (in --recordings-dir) or an MCAP file's path")
    lerobot.add_argument("--out", required=True, metavar="DIR", help="the dataset folder (must not exist, or be empty)")
    lerobot.add_argument("--fps", type=int, default=30, help="frames per second of the dataset (default 30)")
    lerobot.add_argument("--task", default=None,
                         help="the task text of every episode (default: 'teleoperation', or the demonstration's "
                              "action)")
    lerobot.add_argument("--robot", default=None, help="the dataset's robot (default: the first recording's)")
    lerobot.add_argument("--recordings-dir", default=None, metavar="DIR",
                         help="where recording ids are looked up (default: EMBODY_RECORDINGS_DIR or recordings/)")
    lerobot.add_argument("--allow-partial", action="store_true",
                         help="also export recordings cut short by a crash (their complete part)")
    lerobot.set_defaults(func=_lazy("app.recording.lerobot_export:cli_main"))
    ros2bag = formats.add_parser(
        "ros2bag", help="recordings as ROS 2 bags (MCAP), for ros2 bag play and RViz",
        description="Write each recording as a ROS 2 bag DIR/<recording id>/ (MCAP storage, metadata.yaml, ROS 2 "
                    "Jazzy's message types): /joint_states and /tf of the measured arm, the sent commands on "
                    "/joint_trajectory_controller/joint_trajectory, the operator's angles on "
                    "/operator/joint_states, each at its recorded time. Exit status 0 when written, 2 when a "
                    "recording or the output folder is refused (nothing is written then).")
    ros2bag.add_argument("recordings", nargs="+", metavar="RECORDING",
                         help="a recording's id (in --recordings-dir) or an MCAP file's path")
    ros2bag.add_argument("--out", required=True, metavar="DIR",
                         help="the folder of the bags (must not exist, or be empty)")
    ros2bag.add_argument("--robot", default=None, help="the bags' robot (default: the first recording's)")
    ros2bag.add_argument("--ticks", type=float, default=1.0,
                         help="a trajectory point's time_from_start, in command periods: 1..2 (default 1)")
    ros2bag.add_argument("--recordings-dir", default=None, metavar="DIR",
                         help="where recording ids are looked up (default: EMBODY_RECORDINGS_DIR or recordings/)")
    ros2bag.add_argument("--allow-partial", action="store_true",
                         help="also export recordings cut short by a crash (their complete part)")
    ros2bag.set_defaults(func=_lazy("app.recording.ros2bag_export:cli_main"))
