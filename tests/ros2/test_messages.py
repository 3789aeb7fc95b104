"""The message layouts and bytes against an oracle that is not embody's: rosbags' own ROS 2 Jazzy type store.

For every message type embody defines: the fields are the ROS 2 message's, in its order; a message with the
same values serialises to the same bytes in both (so every field's wire type, alignment and the CDR header
agree); rosbags' bytes read back with embody's types; and the DDS type name is the one ROS 2's rmw layers use.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import Nodetype

from app.ros2 import messages
from app.ros2.messages import ROS_TYPES, dds_type_name, ros_type_name
from app.ros2.qos import type_hash, type_hash_user_data

STORE = get_typestore(Stores.ROS2_JAZZY)
EMBODY = {name: cls for cls, name in ROS_TYPES.items()}

_INT = {"int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1)}


def _base(kind: str) -> st.SearchStrategy:
    if kind in _INT:
        return st.integers(*_INT[kind])
    if kind == "float64":
        return st.floats(allow_nan=False, width=64)
    if kind == "string":  # CDR strings end in NUL, so a ROS 2 string holds none
        return st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=12)
    raise AssertionError(f"no strategy for {kind}")


@st.composite
def _pair(draw, ros_name: str):
    """(rosbags message, embody message) with the same random values."""
    ros_kw, ours_kw = {}, {}
    for field, (node, arg) in STORE.fielddefs[ros_name][1]:
        if node == Nodetype.BASE:
            v = draw(_base(arg[0]))
            ros_kw[field], ours_kw[field] = v, v
        elif node == Nodetype.NAME:
            ros_kw[field], ours_kw[field] = draw(_pair(arg))
        elif node == Nodetype.SEQUENCE:
            (inner_node, inner), _ = arg
            if inner_node == Nodetype.BASE and inner[0] == "float64":
                vs = draw(st.lists(_base("float64"), max_size=8))
                ros_kw[field], ours_kw[field] = np.array(vs, dtype=np.float64), vs
            elif inner_node == Nodetype.BASE:
                vs = draw(st.lists(_base(inner[0]), max_size=8))
                ros_kw[field], ours_kw[field] = vs, vs
            else:
                pairs = draw(st.lists(_pair(inner), max_size=3))
                ros_kw[field], ours_kw[field] = [p[0] for p in pairs], [p[1] for p in pairs]
        else:
            raise AssertionError(f"{ros_name}.{field}: no strategy for node {node}")
    return STORE.types[ros_name](**ros_kw), EMBODY[ros_name](**ours_kw)


def _equal(ros, ours) -> bool:
    """rosbags' message and embody's hold the same values (field by field, nested, sequences elementwise)."""
    for f in dataclasses.fields(ours):
        a, b = getattr(ros, f.name), getattr(ours, f.name)
        if dataclasses.is_dataclass(b):
            if not _equal(a, b):
                return False
        elif isinstance(b, list) and b and dataclasses.is_dataclass(b[0]):
            if len(a) != len(b) or not all(_equal(x, y) for x, y in zip(a, b, strict=True)):
                return False
        elif isinstance(a, np.ndarray) or isinstance(b, list):
            if list(a) != list(b):
                return False
        elif a != b:
            return False
    return True


@pytest.mark.parametrize("ros_name", sorted(EMBODY))
def test_each_message_has_the_ros2_fields_in_their_order(ros_name):
    ros_fields = [name for name, _ in STORE.fielddefs[ros_name][1]]
    assert [f.name for f in dataclasses.fields(EMBODY[ros_name])] == ros_fields


def test_embody_defines_every_message_the_link_and_tf_need():
    assert set(EMBODY) == {
        "builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration", "std_msgs/msg/Header",
        "std_msgs/msg/String", "sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
        "trajectory_msgs/msg/JointTrajectoryPoint", "geometry_msgs/msg/TransformStamped",
        "geometry_msgs/msg/Transform", "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion",
        "tf2_msgs/msg/TFMessage"}


@pytest.mark.parametrize("ros_name", sorted(EMBODY))
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_embody_serialises_the_bytes_rosbags_does_and_reads_rosbags_bytes(ros_name, data):
    ros, ours = data.draw(_pair(ros_name))
    wire = ours.serialize()
    assert wire[:4] == b"\x00\x01\x00\x00"  # CDR, little endian: what ROS 2 writes
    assert wire == STORE.serialize_cdr(ros, ros_name)
    assert _equal(STORE.deserialize_cdr(wire, ros_name), ours)
    assert _equal(ros, EMBODY[ros_name].deserialize(STORE.serialize_cdr(ros, ros_name)))


@pytest.mark.parametrize("ros_name", ["sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory"])
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_the_fast_codec_agrees_with_cyclonedds_own_and_reads_big_endian_too(ros_name, data):
    ros, ours = data.draw(_pair(ros_name))
    cls = EMBODY[ros_name]
    assert ours.serialize() == cls.__idl__.serialize(ours)  # the struct path == cyclonedds' field-by-field one
    assert _equal(ros, cls.deserialize(STORE.serialize_cdr(ros, ros_name, little_endian=False)))


@pytest.mark.parametrize("cut", [2, 9, 20, 60])
def test_a_truncated_message_is_a_clear_error(cut):
    msg = messages.JointState(name=["joint_1", "joint_2"], position=[1.0, 2.0])
    with pytest.raises(ValueError, match="malformed JointState|runs past|not plain CDR"):
        messages.JointState.deserialize(msg.serialize()[:cut])


def test_a_joint_trajectory_as_the_driver_sends_it_reads_back_in_rosbags():
    msg = messages.JointTrajectory(joint_names=[f"joint_{i}" for i in range(1, 8)], points=[
        messages.JointTrajectoryPoint(positions=[0.1 * i for i in range(7)],
                                      time_from_start=messages.Duration.from_seconds(0.004))])
    ros = STORE.deserialize_cdr(msg.serialize(), "trajectory_msgs/msg/JointTrajectory")
    assert ros.header.stamp.sec == 0 and ros.header.stamp.nanosec == 0  # zero: "start now"
    assert ros.joint_names == [f"joint_{i}" for i in range(1, 8)]
    assert len(ros.points) == 1
    assert ros.points[0].positions.tolist() == [0.1 * i for i in range(7)]
    assert (ros.points[0].time_from_start.sec, ros.points[0].time_from_start.nanosec) == (0, 4_000_000)
    assert ros.points[0].velocities.size == 0  # positions only: linear interpolation in the controller


def test_dds_type_names_follow_the_rmw_convention():
    # rmw_cyclonedds_cpp / rosidl_typesupport: <package>::msg::dds_::<Name>_
    assert dds_type_name("sensor_msgs/msg/JointState") == "sensor_msgs::msg::dds_::JointState_"
    for cls, ros_name in ROS_TYPES.items():
        package, _, name = ros_name.split("/")
        assert cls.__idl_typename__ == f"{package}::msg::dds_::{name}_"
        assert ros_type_name(cls) == ros_name
    with pytest.raises(ValueError, match="package/msg/Name"):
        dds_type_name("sensor_msgs/JointState")


def test_type_hashes_are_rosbags_and_the_ones_a_jazzy_graph_announces():
    for cls, ros_name in ROS_TYPES.items():
        assert type_hash(cls) == STORE.hash_rihs01(ros_name)
    # as announced by live ROS 2 Jazzy endpoints (REP 2011, RIHS01)
    assert type_hash(messages.JointState) == \
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    assert type_hash(messages.TFMessage) == \
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    assert type_hash_user_data(messages.JointState) == f"typehash={type_hash(messages.JointState)};".encode()


def test_a_quaternion_defaults_to_the_identity_as_its_msg_file_says():
    # geometry_msgs/msg/Quaternion.msg: float64 x 0, y 0, z 0, w 1
    q = messages.Quaternion()
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)


def test_time_and_duration_convert_to_and_from_seconds_and_nanoseconds():
    assert messages.Time.from_ns(1_700_000_000_123_456_789).to_ns() == 1_700_000_000_123_456_789
    t = messages.Time.from_ns(-1)  # just before the epoch: nanosec stays in [0, 1e9)
    assert (t.sec, t.nanosec) == (-1, 999_999_999)
    d = messages.Duration.from_seconds(0.002)
    assert (d.sec, d.nanosec) == (0, 2_000_000)
    assert math.isclose(messages.Duration.from_seconds(1.5).to_seconds(), 1.5)
