"""`embody export ros2bag`: bags read back with readers of their own (rosbags' rosbag2 reader and ROS 2 Jazzy
typestore, the `mcap` package, PyYAML), every topic, type, count, stamp and value checked against the recording,
the TF tree against the URDF's own joints, and bad input refused with nothing written."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from app.operator.angles import ANGLE_NAMES
from app.recording import ros2bag_export
from app.recording.export import ExportError
from app.recording.ros2bag_export import export_ros2bag
from app.recording.store import repair
from tests.recording.lerobot_data import make_recording

JAZZY = get_typestore(Stores.ROS2_JAZZY)
GEN3_JOINTS = [f"joint_{i}" for i in range(1, 8)]
#: What the bag must hold: topic -> ROS 2 type (as ROS 2's drivers and tools name them).
TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/joint_trajectory_controller/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "/operator/joint_states": "sensor_msgs/msg/JointState",
}


def read_bag(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(bag timestamp ns, deserialised message)], through rosbags' reader and Jazzy's typestore."""
    out: dict[str, list[tuple[int, object]]] = {}
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        for conn, timestamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((timestamp, JAZZY.deserialize_cdr(raw, conn.msgtype)))
    return out


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def urdf_joints(urdf: Path) -> dict[str, tuple[str, str, np.ndarray, np.ndarray, np.ndarray | None]]:
    """child link -> (joint name, parent link, origin translation, origin rotation, axis or None when fixed), read
    from the URDF's XML (URDF rpy: fixed-axis roll, pitch, yaw, R = Rz(y) Ry(p) Rx(r))."""
    out = {}
    for joint in ET.parse(urdf).getroot().iter("joint"):
        origin = joint.find("origin")
        xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
        r, p, y = (float(v) for v in origin.get("rpy", "0 0 0").split())
        rot = _rot(np.array([0, 0, 1.0]), y) @ _rot(np.array([0, 1.0, 0]), p) @ _rot(np.array([1.0, 0, 0]), r)
        axis = None
        if joint.get("type") != "fixed":
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
        out[joint.find("child").get("link")] = (joint.get("name"), joint.find("parent").get("link"), xyz, rot, axis)
    return out


def quat_matrix(q) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_a_bag_holds_every_recorded_message_at_its_time_with_its_values(tmp_path, gen3):
    rec, data = make_recording(tmp_path, "alpha", n=300, measured=True, dynamics=True, seed=4)
    summary = export_ros2bag([rec], tmp_path / "bags")
    bag = tmp_path / "bags" / rec.stem
    assert summary["bags"][0]["messages"] == {topic: 300 for topic in TOPICS}
    got = read_bag(bag)
    n = len(data["t_target"])
    for topic in TOPICS:
        assert len(got[topic]) == n, topic
        for timestamp, msg in got[topic]:  # the header stamp is the bag's time, the recording's log time
            stamps = [stamp_ns(t) for t in msg.transforms] if topic == "/tf" else [stamp_ns(msg)]
            assert set(stamps) == {timestamp}

    states = got["/joint_states"]
    assert [t for t, _ in states] == data["t_target"].tolist()
    for k, (_, msg) in enumerate(states):  # the measured arm
        assert msg.name == GEN3_JOINTS and msg.header.frame_id == ""
        np.testing.assert_array_equal(msg.position, data["q_measured"][k])
        np.testing.assert_array_equal(msg.velocity, data["dq_measured"][k])
        np.testing.assert_array_equal(msg.effort, data["tau"][k])

    tick = float(np.median(np.diff(data["t_target"])))
    trajectories = got["/joint_trajectory_controller/joint_trajectory"]
    assert [t for t, _ in trajectories] == data["t_target"].tolist()
    for k, (_, msg) in enumerate(trajectories):  # the sent command, one point, as a driver sends it
        assert msg.joint_names == GEN3_JOINTS and len(msg.points) == 1
        (point,) = msg.points
        np.testing.assert_array_equal(point.positions, data["q"][k])
        assert len(point.velocities) == len(point.accelerations) == len(point.effort) == 0
        reach = point.time_from_start.sec * 1e9 + point.time_from_start.nanosec
        assert abs(reach - tick) <= 1  # one command period

    operator = got["/operator/joint_states"]
    assert [t for t, _ in operator] == data["t_frame"].tolist()
    for k, (_, msg) in enumerate(operator):
        assert msg.name == list(ANGLE_NAMES) and len(msg.name) == 12
        np.testing.assert_allclose(msg.position, np.radians(data["angles"][k]), rtol=1e-12, atol=1e-15)
        assert len(msg.velocity) == len(msg.effort) == 0


def test_the_tf_tree_is_the_urdfs_every_link_chained_to_base_link(tmp_path, gen3):
    rec, data = make_recording(tmp_path, "tree", n=40, measured=True, seed=5)
    export_ros2bag([rec], tmp_path / "bags")
    joints = urdf_joints(gen3.urdf_path)
    links = {link.get("name") for link in ET.parse(gen3.urdf_path).getroot().iter("link")}
    assert len(links) == 9 and links - set(joints) == {"base_link"}
    index = {name: GEN3_JOINTS.index(name) for name, *_ in joints.values() if name in GEN3_JOINTS}
    tf = read_bag(tmp_path / "bags" / rec.stem)["/tf"]
    for k, (_, msg) in enumerate(tf):
        parents = {t.child_frame_id: t.header.frame_id for t in msg.transforms}
        assert len(parents) == len(msg.transforms) == len(links) - 1 and set(parents) == links - {"base_link"}
        for child in parents:  # each link reaches base_link through its parents
            seen, frame = [], child
            while frame != "base_link":
                assert frame not in seen
                seen.append(frame)
                frame = parents[frame]
        q = data["q_measured"][k]
        for t in msg.transforms:  # each from its URDF parent, at the measured joints
            name, parent, xyz, rot, axis = joints[t.child_frame_id]
            assert t.header.frame_id == parent
            expected = rot if axis is None else rot @ _rot(axis, q[index[name]])
            tr = t.transform.translation
            np.testing.assert_allclose([tr.x, tr.y, tr.z], xyz, atol=1e-9)
            np.testing.assert_allclose(quat_matrix(t.transform.rotation), expected, atol=1e-9)


def test_the_bag_is_a_jazzy_rosbag2_bag(tmp_path):
    rec, data = make_recording(tmp_path, "meta", n=120, seed=6)
    export_ros2bag([rec], tmp_path / "bags")
    bag = tmp_path / "bags" / rec.stem
    # Types: ROS 2 Jazzy's definitions and type hashes, as rosbags' Jazzy typestore has them
    with Reader(bag) as reader:
        for conn in reader.connections:
            assert conn.digest == JAZZY.hash_rihs01(conn.msgtype)
            assert conn.msgdef.data == JAZZY.generate_msgdef(conn.msgtype, ros_version=2)[0]
            assert conn.ext.serialization_format == "cdr"
    # metadata.yaml: the fields `ros2 bag info` and `ros2 bag play` read
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    first = int(min(data["t_target"].min(), data["t_frame"].min()))
    last = int(max(data["t_target"].max(), data["t_frame"].max()))
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["starting_time"]["nanoseconds_since_epoch"] == first
    assert info["duration"]["nanoseconds"] == last - first
    assert info["message_count"] == 4 * 120
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert all((bag / p).is_file() for p in info["relative_file_paths"])
    [file] = info["files"]
    assert file["path"] == info["relative_file_paths"][0] and file["message_count"] == 4 * 120
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(TOPICS)
    for name, entry in topics.items():
        meta = entry["topic_metadata"]
        assert meta["type"] == TOPICS[name] and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == JAZZY.hash_rihs01(TOPICS[name])
        assert isinstance(meta["offered_qos_profiles"], list) and entry["message_count"] == 120
    assert info["custom_data"]["embody.recording"] == rec.stem and info["custom_data"]["embody.robot"] == "gen3"
    # The storage file: an MCAP file of ROS 2's profile, read by the mcap package
    with open(bag / info["relative_file_paths"][0], "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.name: s.encoding for s in summary.schemas.values()} == {t: "ros2msg" for t in TOPICS.values()}
        assert {c.topic: c.message_encoding for c in summary.channels.values()} == dict.fromkeys(TOPICS, "cdr")
        assert sum(summary.statistics.channel_message_counts.values()) == 4 * 120


def test_demonstration_and_calibration_recordings_export_too(tmp_path):
    demo, data = make_recording(tmp_path, "demo", kind="demonstration", n=60, rate_hz=100.0,
                                extra_meta={"action": "wave"}, seed=7)
    calib, _ = make_recording(tmp_path, "calib", kind="calibration", n=50, seed=8)
    summary = export_ros2bag([demo, calib], tmp_path / "bags", ticks=2.0)
    assert [b["recording"] for b in summary["bags"]] == [demo.stem, calib.stem]
    assert sorted(p.name for p in (tmp_path / "bags").iterdir()) == sorted([demo.stem, calib.stem])
    got = read_bag(tmp_path / "bags" / demo.stem)
    assert {t: len(m) for t, m in got.items()} == dict.fromkeys(TOPICS, 60)
    # without q_measured the measured arm is the sent one
    for (_, js), q in zip(got["/joint_states"], data["q"], strict=True):
        np.testing.assert_array_equal(js.position, q)
        assert len(js.velocity) == len(js.effort) == 0
    tick = float(np.median(np.diff(data["t_target"])))
    for _, msg in got["/joint_trajectory_controller/joint_trajectory"]:
        reach = msg.points[0].time_from_start.sec * 1e9 + msg.points[0].time_from_start.nanosec
        assert abs(reach - 2 * tick) <= 1
    with Reader(tmp_path / "bags" / calib.stem) as reader:
        assert reader.message_count == 4 * 50


def _no_leftovers(parent: Path, out: Path) -> None:
    assert not out.exists()
    assert not [p for p in parent.iterdir() if p.name.endswith(".part")]


def test_bad_recordings_are_refused_as_the_lerobot_export_refuses_them_and_nothing_is_written(tmp_path):
    good, data = make_recording(tmp_path, "good", n=200, crash_after=100)
    parent = tmp_path / "out"
    parent.mkdir()
    out = parent / "bags"

    panda, _ = make_recording(tmp_path, "panda", robot="panda", n=20)
    with pytest.raises(ExportError, match="robot 'panda', the export is of 'gen3': one export holds one robot"):
        export_ros2bag([good, panda], out)
    with pytest.raises(ExportError, match="robot 'gen3', the export is of 'panda'"):
        export_ros2bag([good], out, robot="panda")
    _no_leftovers(parent, out)
    nosuch, _ = make_recording(tmp_path, "nosuch", robot="nosuch", n=5)
    with pytest.raises(ExportError, match="unknown robot 'nosuch'"):
        export_ros2bag([nosuch], out)

    empty, _ = make_recording(tmp_path, "empty", n=0)
    with pytest.raises(ExportError, match="empty: 0 robot targets and 0 operator frames"):
        export_ros2bag([good, empty], out)
    _no_leftovers(parent, out)

    crashed = tmp_path / "crashed-20260101T000000Z.mcap"
    crashed.write_bytes(data["crashed"] + b"\x05\x40\x00")  # cut mid-record: still being written, or a crash
    with pytest.raises(ExportError, match="incomplete"):
        export_ros2bag([crashed], out)
    assert repair(crashed)  # what the server does on its next start
    with pytest.raises(ExportError, match="cut short by a crash"):
        export_ros2bag([crashed], out)
    _no_leftovers(parent, out)
    partial = export_ros2bag([crashed], out, allow_partial=True)
    assert partial["bags"][0]["partial"] is True
    with Reader(out / crashed.stem) as reader:
        assert 50 <= reader.topics["/joint_states"].msgcount < 200

    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"hello")
    with pytest.raises(ExportError, match="not an MCAP"):
        export_ros2bag([not_mcap], parent / "other")
    with pytest.raises(ExportError, match="named twice"):
        export_ros2bag([good, good], parent / "other")
    with pytest.raises(ExportError, match="ticks must be 1..2"):
        export_ros2bag([good], parent / "other", ticks=3.0)
    with pytest.raises(ExportError, match="not an empty folder"):
        export_ros2bag([good], out)  # the partial one is there: nothing is overwritten
    assert [p.name for p in out.iterdir()] == [crashed.stem]
    _no_leftovers(parent, parent / "other")


def test_a_failure_while_writing_leaves_nothing(tmp_path, monkeypatch):
    a, _ = make_recording(tmp_path, "a", n=30, seed=1)
    b, _ = make_recording(tmp_path, "b", n=30, seed=2)
    real = ros2bag_export.write_bag
    written = []

    def failing(rec, bag, ticks):
        if written:
            raise OSError(28, "No space left on device")
        written.append(real(rec, bag, ticks))
        return written[-1]

    monkeypatch.setattr(ros2bag_export, "write_bag", failing)
    out = tmp_path / "out" / "bags"
    with pytest.raises(OSError, match="No space left"):
        export_ros2bag([a, b], out)
    assert written  # the first bag was written, and went with the rest
    _no_leftovers(out.parent, out)


def test_cli_writes_the_bags_and_a_mistake_is_one_line(tmp_path):
    rec, data = make_recording(tmp_path, "clirec", n=80, measured=True)
    out = tmp_path / "bags"
    cmd = [sys.executable, "-m", "app.cli", "export", "ros2bag"]
    ok = subprocess.run([*cmd, rec.stem, "--recordings-dir", str(tmp_path), "--out", str(out), "--ticks", "1.5"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert f"bag {out / rec.stem}: 80 /joint_states, 80 /tf" in ok.stdout and "1 bags, robot gen3" in ok.stdout
    got = read_bag(out / rec.stem)
    tick = float(np.median(np.diff(data["t_target"])))
    reach = got["/joint_trajectory_controller/joint_trajectory"][0][1].points[0].time_from_start
    assert abs(reach.sec * 1e9 + reach.nanosec - 1.5 * tick) <= 1
    other = tmp_path / "other"
    crashed = tmp_path / "cut-20260101T000000Z.mcap"
    crashed.write_bytes(rec.read_bytes()[:-100])
    for args, fragment in (
            ([rec.stem, "--recordings-dir", str(tmp_path), "--out", str(out)], "not an empty folder"),
            (["nosuch", "--recordings-dir", str(tmp_path), "--out", str(other)], "nosuch: no such MCAP file"),
            ([str(crashed), "--out", str(other)], "incomplete"),
            ([rec.stem, "--recordings-dir", str(tmp_path), "--out", str(other), "--ticks", "0.5"], "ticks must be"),
            ([rec.stem, "--recordings-dir", str(tmp_path), "--out", str(other), "--robot", "panda"],
             "the export is of 'panda'"),
            ([rec.stem, "--ticks", "x", "--out", str(other)], "invalid float value"),
            ([rec.stem], "the following arguments are required: --out")):
        bad = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2, bad.stderr
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in bad.stderr, bad.stderr
        assert lines[0].startswith("embody export ros2bag: ") and fragment in lines[0]
    assert not other.exists()
