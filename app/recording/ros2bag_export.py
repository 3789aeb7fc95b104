"""ROS 2 bags from recordings: what a ROS 2 graph around the arm would have carried, for `ros2 bag play`, RViz
and the rest of ROS 2's tools.

Each recording (teleoperation, demonstration or calibration) becomes one bag, written with `rosbags`: MCAP
storage, a `metadata.yaml` (rosbag2 metadata version 9, as ROS 2 Jazzy writes it) and ROS 2 Jazzy's message
definitions (rosbags' typestore, with their type hashes). One message per recorded message:

- `/joint_states` (sensor_msgs/msg/JointState), from each /robot/target: the measured arm (`q_measured`, else
  `q`; velocity `dq_measured` and effort `tau` when recorded);
- `/tf` (tf2_msgs/msg/TFMessage), from each /robot/target: every link of that measured arm, each in its URDF
  parent's frame (the transforms robot_state_publisher computes from those joint states);
- `/joint_trajectory_controller/joint_trajectory` (trajectory_msgs/msg/JointTrajectory), from each
  /robot/target: the sent `q` as a ROS 2 driver sends it to joint_trajectory_controller, one point with the
  joint names and positions only, reached `ticks` command periods (1 to 2) after it was sent;
- `/operator/joint_states` (sensor_msgs/msg/JointState), from each /operator/frame: the 12 angles, named as in
  app.operator.angles, in radians.

The joint names are the robot description's (`joint_1`..`joint_7` on the Gen3, as ros2_kortex names them). The
command period is the median interval between the recording's targets. Every message carries its recorded log
time (the server's wall clock) as its header stamp and as the bag's timestamp. joint_trajectory_controller
ignores a trajectory whose non-zero stamp plus `time_from_start` lies before its clock's now, so a bag played
beside a running controller does not move the arm.

The recording's other channels (/robot/state, /events, /demo/pair, Foxglove's /tf and /scene) are not in the bag.
Refusals and the output folder follow app.recording.export: `out` holds one bag per recording,
`out/<recording id>/`, all written or none.
"""

from __future__ import annotations

import heapq
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Final

import numpy as np
import pinocchio as pin

from app import __version__
from app.core.paths import recordings_dir
from app.operator.angles import ANGLE_NAMES, N_ANGLES
from app.recording import topics
from app.recording.export import (
    ExportError,
    archive_folder,
    check_archive,
    check_names,
    check_out,
    check_recording,
    recording_robot,
    require_meta,
    resolve_recording,
    vector,
    write_folder,
)
from app.recording.foxglove import FoxgloveScene
from app.recording.store import read_messages
from app.robots.description import RobotDescription

JOINT_STATES: Final = "/joint_states"
TF: Final = "/tf"
JOINT_TRAJECTORY: Final = "/joint_trajectory_controller/joint_trajectory"
OPERATOR_JOINT_STATES: Final = "/operator/joint_states"
#: Every topic of a bag and its ROS 2 type, in the order the bag declares them.
BAG_TOPICS: Final = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    TF: "tf2_msgs/msg/TFMessage",
    JOINT_TRAJECTORY: "trajectory_msgs/msg/JointTrajectory",
    OPERATOR_JOINT_STATES: "sensor_msgs/msg/JointState",
}
#: rosbag2's metadata version of ROS 2 Jazzy.
BAG_VERSION: Final = 9
#: Any kind of recording makes a bag.
BAG_KINDS: Final = topics.RECORDING_KINDS
#: A trajectory point's `time_from_start`, in command periods (a driver's range).
DEFAULT_TICKS: Final = 1.0
TICKS_RANGE: Final = (1.0, 2.0)
#: The command period of a recording with fewer than two targets (no interval to measure), ns.
FALLBACK_TICK_NS: Final = 10_000_000


@cache
def typestore() -> Any:
    """rosbags' typestore of ROS 2 Jazzy's message definitions (rosbags is imported on the first export, not
    with the API that imports this module)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@dataclass
class Target:
    """One /robot/target, as the bag needs it (rad, rad/s, N m)."""

    log_ns: int
    q: list[float]
    q_measured: list[float]
    dq_measured: list[float] | None
    tau: list[float] | None


@dataclass
class BagRecording:
    """One recording's messages for its bag, each stream in time order."""

    recording: str
    kind: str
    robot: RobotDescription
    model_id: str | None
    targets: list[Target]
    frames: list[tuple[int, list[float]]]  # (log ns, the 12 angles in deg)
    partial: bool = False

    @property
    def tick_ns(self) -> int:
        """The command period: the median interval between consecutive targets."""
        gaps = np.diff([t.log_ns for t in self.targets])
        gaps = gaps[gaps > 0]
        return int(np.median(gaps)) if len(gaps) else FALLBACK_TICK_NS


def _optional(msg: dict[str, Any], key: str, n: int, where: str) -> list[float] | None:
    value = msg.get(key)
    return None if value is None else vector(value, n, where, key)


def load_recording(path: str | Path, robot: str | None = None, allow_partial: bool = False) -> BagRecording:
    """Read one recording for its bag; ExportError says why a recording cannot be one."""
    path = Path(path)
    name = path.stem
    partial = check_recording(path, allow_partial)
    meta: dict[str, Any] | None = None
    raw_targets: list[tuple[int, dict[str, Any]]] = []
    raw_frames: list[tuple[int, dict[str, Any]]] = []
    for topic, log_ns, msg in read_messages(path, (topics.META, topics.ROBOT_TARGET, topics.OPERATOR_FRAME)):
        if topic == topics.META and meta is None:
            meta = msg
        elif topic == topics.ROBOT_TARGET:
            raw_targets.append((log_ns, msg))
        elif topic == topics.OPERATOR_FRAME:
            raw_frames.append((log_ns, msg))
    meta = require_meta(name, meta)
    kind = meta.get("kind")
    if kind not in BAG_KINDS:
        raise ExportError(f"{name}: a {kind!r} recording; the kinds of recording are {', '.join(BAG_KINDS)}")
    desc = recording_robot(name, meta, robot, "export")
    if not raw_targets and not raw_frames:
        raise ExportError(f"{name}: the recording is empty: 0 robot targets and 0 operator frames (a bag needs one "
                          "of them)")
    dof = desc.dof
    targets = []
    for i, (log_ns, msg) in sorted(enumerate(raw_targets), key=lambda e: e[1][0]):
        where = f"{name}: {topics.ROBOT_TARGET} message {i}"
        q = vector(msg.get("q"), dof, where, "q")
        measured = _optional(msg, "q_measured", dof, where)
        targets.append(Target(log_ns, q, q if measured is None else measured,
                              _optional(msg, "dq_measured", dof, where), _optional(msg, "tau", dof, where)))
    frames = [(log_ns, vector(msg.get("angles"), N_ANGLES, f"{name}: {topics.OPERATOR_FRAME} message {j}", "angles"))
              for j, (log_ns, msg) in sorted(enumerate(raw_frames), key=lambda e: e[1][0])]
    return BagRecording(recording=name, kind=str(kind), robot=desc, model_id=meta.get("model_id"), targets=targets,
                        frames=frames, partial=partial)


# -- messages -----------------------------------------------------------------------------------------------------
def _stamp(ts: Any, log_ns: int) -> Any:
    return ts.types["builtin_interfaces/msg/Time"](sec=log_ns // 1_000_000_000, nanosec=log_ns % 1_000_000_000)


def _header(ts: Any, log_ns: int, frame_id: str = "") -> Any:
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, log_ns), frame_id=frame_id)


def _array(values: Sequence[float] | None) -> np.ndarray:
    return np.asarray(values if values is not None else (), dtype=np.float64)


def joint_state(ts: Any, log_ns: int, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float] | None = None, effort: Sequence[float] | None = None) -> Any:
    return ts.types["sensor_msgs/msg/JointState"](header=_header(ts, log_ns), name=list(names),
                                                  position=_array(position), velocity=_array(velocity),
                                                  effort=_array(effort))


def joint_trajectory(ts: Any, log_ns: int, names: Sequence[str], q: Sequence[float], time_from_start_ns: int) -> Any:
    """What a driver sends joint_trajectory_controller each tick: one point, positions only."""
    t = ts.types
    point = t["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=_array(q), velocities=_array(None), accelerations=_array(None), effort=_array(None),
        time_from_start=t["builtin_interfaces/msg/Duration"](sec=time_from_start_ns // 1_000_000_000,
                                                            nanosec=time_from_start_ns % 1_000_000_000))
    return t["trajectory_msgs/msg/JointTrajectory"](header=_header(ts, log_ns), joint_names=list(names),
                                                    points=[point])


class ArmFrames:
    """The measured arm's links as /tf: each link from its URDF parent link. The link poses come from the
    Foxglove scene's transforms (app.recording.foxglove: every link in the base frame); each is expressed in its
    parent's frame here (`relative`), as robot_state_publisher sends them, so a robot_state_publisher fed the
    bag's /joint_states agrees with the bag's /tf."""

    def __init__(self, description: RobotDescription) -> None:
        self.scene = FoxgloveScene(description)
        self.base = self.scene.base
        self.links = self.scene.links
        self.parents = link_parents(self.scene.kin.model, self.base, self.links)

    def message(self, ts: Any, log_ns: int, q: Sequence[float]) -> Any:
        t = ts.types
        world: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]] = {
            self.base: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))}
        for tr in self.scene.transforms(log_ns, q, None)["transforms"]:
            if tr["parent_frame_id"] == self.base and tr["child_frame_id"] in self.parents:
                p, r = tr["translation"], tr["rotation"]
                world[tr["child_frame_id"]] = ((p["x"], p["y"], p["z"]), (r["x"], r["y"], r["z"], r["w"]))
        out = []
        for link in self.links:
            parent = self.parents[link]
            xyz, xyzw = relative(world[parent], world[link])
            out.append(t["geometry_msgs/msg/TransformStamped"](
                header=_header(ts, log_ns, parent), child_frame_id=link,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=xyzw[0], y=xyzw[1], z=xyzw[2], w=xyzw[3]))))
        return t["tf2_msgs/msg/TFMessage"](transforms=out)


Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]  # translation, quaternion x, y, z, w


def relative(parent: Pose, child: Pose) -> Pose:
    """The pose of `child` in `parent`'s frame, both given in one frame: (q_p* v q_p for the translation
    difference v, q_p* q_c for the rotation), on Python floats (one call per link of every target)."""
    (px, py, pz), (ax, ay, az, aw) = parent
    (cx, cy, cz), (bx, by, bz, bw) = child
    ax, ay, az = -ax, -ay, -az  # the inverse of a unit quaternion: its conjugate
    vx, vy, vz = cx - px, cy - py, cz - pz
    tx, ty, tz = 2 * (ay * vz - az * vy), 2 * (az * vx - ax * vz), 2 * (ax * vy - ay * vx)
    xyz = (vx + aw * tx + ay * tz - az * ty, vy + aw * ty + az * tx - ax * tz, vz + aw * tz + ax * ty - ay * tx)
    xyzw = (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)
    return xyz, xyzw


def link_parents(model: Any, base: str, links: Sequence[str]) -> dict[str, str]:
    """Each link's parent link in the URDF's tree (the nearest body frame above it, through its joint and any
    fixed frames between); `base` for a link with none above it."""
    out = {}
    for link in links:
        fid, parent = model.getFrameId(link), base
        while fid != 0:  # frame 0 is pinocchio's universe; every frame's parent has a lower index
            fid = model.frames[fid].parentFrame
            if model.frames[fid].type == pin.FrameType.BODY:
                parent = model.frames[fid].name
                break
        out[link] = parent
    return out


def bag_messages(rec: BagRecording, ticks: float = DEFAULT_TICKS) -> Iterator[tuple[int, str, Any]]:
    """(log ns, topic, message) of the whole bag, in time order (at one time: a target's joint states, /tf and
    trajectory, then the operator's)."""
    ts = typestore()
    names = rec.robot.joint_names
    frames = ArmFrames(rec.robot) if rec.targets else None
    time_from_start = int(round(ticks * rec.tick_ns))

    def from_targets() -> Iterator[tuple[int, int, str, Any]]:
        for k, tgt in enumerate(rec.targets):
            key = 3 * k
            yield tgt.log_ns, key, JOINT_STATES, joint_state(ts, tgt.log_ns, names, tgt.q_measured, tgt.dq_measured,
                                                              tgt.tau)
            yield tgt.log_ns, key + 1, TF, frames.message(ts, tgt.log_ns, tgt.q_measured)
            yield tgt.log_ns, key + 2, JOINT_TRAJECTORY, joint_trajectory(ts, tgt.log_ns, names, tgt.q,
                                                                          time_from_start)

    def from_frames() -> Iterator[tuple[int, int, str, Any]]:
        for k, (log_ns, angles) in enumerate(rec.frames):
            yield log_ns, 3 * len(rec.targets) + k, OPERATOR_JOINT_STATES, joint_state(
                ts, log_ns, ANGLE_NAMES, np.deg2rad(angles))

    for log_ns, _, topic, msg in heapq.merge(from_targets(), from_frames()):
        yield log_ns, topic, msg


def write_bag(rec: BagRecording, bag: Path, ticks: float = DEFAULT_TICKS) -> dict[str, int]:
    """Write one recording's bag at `bag` (a folder that must not exist); returns its message count per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    counts = dict.fromkeys(BAG_TOPICS, 0)
    with Writer(bag, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP) as writer:
        for key, value in (("recording", rec.recording), ("kind", rec.kind), ("robot", rec.robot.name),
                           ("model_id", rec.model_id or ""), ("partial", str(rec.partial).lower()),
                           ("version", __version__)):
            writer.set_custom_data(f"embody.{key}", value)
        connections = {topic: writer.add_connection(topic, msgtype, typestore=ts)
                       for topic, msgtype in BAG_TOPICS.items()}
        for log_ns, topic, msg in bag_messages(rec, ticks):
            writer.write(connections[topic], log_ns, ts.serialize_cdr(msg, BAG_TOPICS[topic]))
            counts[topic] += 1
    return counts


def export_ros2bag(recordings: Sequence[str | Path], out: str | Path, robot: str | None = None,
                   allow_partial: bool = False, ticks: float = DEFAULT_TICKS) -> dict[str, Any]:
    """Write each recording (an MCAP path) as a ROS 2 bag `out/<recording id>/`; returns their summary. Every
    recording is read and checked before anything is written."""
    out = Path(out)
    if not recordings:
        raise ExportError("no recordings to export")
    if not TICKS_RANGE[0] <= ticks <= TICKS_RANGE[1]:
        raise ExportError(f"ticks must be {TICKS_RANGE[0]:g}..{TICKS_RANGE[1]:g} command periods, got {ticks}")
    check_out(out)
    recs: list[BagRecording] = []
    for path in recordings:
        rec = load_recording(path, robot=robot, allow_partial=allow_partial)
        robot = rec.robot.name
        recs.append(rec)
    check_names([r.recording for r in recs])
    written: list[dict[str, Any]] = []

    def fill(tmp: Path) -> None:
        for rec in recs:
            counts = write_bag(rec, tmp / rec.recording, ticks)
            written.append({"recording": rec.recording, "kind": rec.kind, "messages": counts,
                            "tick_ms": rec.tick_ns / 1e6, "partial": rec.partial})

    write_folder(out, fill)
    return {"out": str(out), "robot": robot, "bags": written}


def export_archive(recording: str | Path, name: str, archive: str = "zip", **options: Any) -> tuple[bytes, str]:
    """One recording's bag as an archive holding the bag as one folder `name/`: (its bytes, its file name).
    `options` are those of `export_ros2bag`; the files are written in a temporary folder removed afterwards."""
    check_archive(archive)
    with tempfile.TemporaryDirectory(prefix="embody-export-") as tmp:
        export_ros2bag([recording], Path(tmp) / "bags", **options)
        return archive_folder(Path(tmp) / "bags" / Path(recording).stem, name, archive), f"{name}.{archive}"


def cli_main(args: Any) -> int:
    """Handler of `embody export ros2bag` (argparse declared in app/recording/commands.py)."""
    import sys

    directory = Path(args.recordings_dir) if args.recordings_dir else recordings_dir()
    try:
        paths = [resolve_recording(r, directory) for r in args.recordings]
        summary = export_ros2bag(paths, args.out, robot=args.robot, allow_partial=args.allow_partial,
                                 ticks=args.ticks)
    except ExportError as exc:
        print(f"embody export ros2bag: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"embody export ros2bag: {exc.strerror or exc}: {exc.filename or args.out}", file=sys.stderr)
        return 2
    for bag in summary["bags"]:
        counts = ", ".join(f"{n} {topic}" for topic, n in bag["messages"].items())
        print(f"bag {Path(summary['out']) / bag['recording']}: {counts}"
              + (" (partial: cut by a crash)" if bag["partial"] else ""))
    print(f"wrote {summary['out']}: {len(summary['bags'])} bags, robot {summary['robot']}")
    return 0
