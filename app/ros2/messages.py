"""ROS 2 messages as Cyclone DDS types: the layouts ROS 2 puts on the wire, with ROS 2's DDS type names.

Each class is a `cyclonedds.idl.IdlStruct` whose fields are the message's fields in its `.msg` order and whose
`typename` is the one `rmw_cyclonedds_cpp` gives the type on the wire: `<package>::msg::dds_::<Name>_`. The
structs are final (plain CDR, XCDR1), as every ROS 2 message is, so what a cyclonedds writer sends is the byte
layout a ROS 2 node reads, and the other way round. `ROS_TYPES` maps each class to its ROS 2 name
(`sensor_msgs/msg/JointState`), which the endpoints announce with the type's hash (`app.ros2.qos`).

The set is what embody exchanges with a ROS 2 arm: `builtin_interfaces` Time/Duration, `std_msgs` Header and
String (`/robot_description`), `sensor_msgs/JointState` (`/joint_states`), `trajectory_msgs` JointTrajectory
and JointTrajectoryPoint (the trajectory controller's topic), and `geometry_msgs` Vector3, Quaternion,
Transform, TransformStamped with `tf2_msgs/TFMessage` (`/tf`). Field defaults are the messages' own (a
Quaternion's `w` is 1).

JointState and JointTrajectory, sent and read every tick, serialise through `app.ros2.cdr` (a few `struct`
calls) rather than cyclonedds' field-by-field Python serialiser; anything it does not cover (another byte
order asked for, a header-less buffer, XCDR2) goes to cyclonedds'. `PackedJointStates` goes further for a
publisher of one arm's states: the bytes laid out once, each message packing only its stamp and values into
them. No `from __future__ import annotations`
here: cyclonedds reads the field types from the live annotations.
"""


import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

from cyclonedds.idl import Endianness, IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32

from app.ros2.cdr import CdrReader, CdrWriter

NS_PER_S: Final = 1_000_000_000


def dds_type_name(ros_name: str) -> str:
    """`pkg/msg/Name` -> `pkg::msg::dds_::Name_`, the DDS type name ROS 2's rmw layers give a message."""
    parts = ros_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"not a ROS 2 message type name (package/msg/Name): {ros_name!r}")
    return f"{parts[0]}::msg::dds_::{parts[2]}_"


class _FastCdr(IdlStruct):
    """A message with its own plain-CDR codec (`_write`, `_read`), used where it applies."""

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:  # noqa: ANN001 - IdlStruct's
        if buffer is None and endianness in (None, Endianness.Little) and not use_version_2:
            w = CdrWriter()
            self._write(w)
            return w.getvalue()
        return super().serialize(buffer=buffer, endianness=endianness, use_version_2=use_version_2)

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None):  # noqa: ANN001, ANN206 - IdlStruct's
        if has_header and use_version_2 is None and isinstance(data, bytes | bytearray | memoryview) \
                and bytes(data[:2]) in (b"\x00\x00", b"\x00\x01"):
            try:
                return cls._read(CdrReader(data))
            except (struct.error, UnicodeDecodeError) as err:
                raise ValueError(f"a malformed {cls.__name__}: {err}") from None
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)

    def _write(self, w: CdrWriter) -> None:
        raise NotImplementedError

    @classmethod
    def _read(cls, r: CdrReader):  # noqa: ANN206
        raise NotImplementedError


@dataclass
class Time(IdlStruct, typename=dds_type_name("builtin_interfaces/msg/Time")):
    sec: int32 = 0
    nanosec: uint32 = 0

    @classmethod
    def from_ns(cls, ns: int) -> "Time":
        """The time `ns` nanoseconds after the epoch (negative: before it, nanosec still in [0, 1e9))."""
        sec, nanosec = divmod(int(ns), NS_PER_S)
        return cls(sec=sec, nanosec=nanosec)

    def to_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


@dataclass
class Duration(IdlStruct, typename=dds_type_name("builtin_interfaces/msg/Duration")):
    sec: int32 = 0
    nanosec: uint32 = 0

    @classmethod
    def from_seconds(cls, s: float) -> "Duration":
        sec, nanosec = divmod(round(s * NS_PER_S), NS_PER_S)
        return cls(sec=sec, nanosec=nanosec)

    def to_seconds(self) -> float:
        return self.sec + self.nanosec / NS_PER_S


@dataclass
class Header(IdlStruct, typename=dds_type_name("std_msgs/msg/Header")):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class String(IdlStruct, typename=dds_type_name("std_msgs/msg/String")):
    data: str = ""


@dataclass
class JointState(_FastCdr, typename=dds_type_name("sensor_msgs/msg/JointState")):
    """Joints by name; `position` (rad), `velocity` (rad/s) and `effort` (N m) are each empty or one per name."""

    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)

    def _write(self, w: CdrWriter) -> None:
        _write_header(w, self.header)
        w.strings(self.name)
        w.f64s(self.position)
        w.f64s(self.velocity)
        w.f64s(self.effort)

    @classmethod
    def _read(cls, r: CdrReader) -> "JointState":
        return cls(header=_read_header(r), name=r.strings(), position=r.f64s(), velocity=r.f64s(), effort=r.f64s())


class PackedJointStates:
    """JointStates for one set of joints, serialised by packing a stamp and the values into bytes laid out once.

    The names (and so every offset after them) are the same in each message a publisher of one arm sends, so
    the plain-CDR bytes are built once, `JointState.serialize()`'s layout exactly, and `pack` writes only the
    stamp and the values into them: two `struct.pack_into` calls. `effort`: whether the messages carry one
    effort per joint (else an empty effort sequence).
    """

    __slots__ = ("_buf", "_values", "_stamp", "_n", "_at", "effort")

    def __init__(self, names: Sequence[str], *, effort: bool, frame_id: str = "") -> None:
        n = len(names)
        if not n:
            raise ValueError("a JointState layout needs at least one joint")
        w = CdrWriter()
        _write_header(w, Header(frame_id=frame_id))
        w.strings(names)
        zeros = [0.0] * n
        starts = [w.f64s(zeros), w.f64s(zeros), w.f64s(zeros if effort else [])]
        self._buf = bytearray(w.getvalue())
        # the values from the first position on: each sequence's values, then the next one's count and padding
        fmt, end = f"<{n}d", starts[0] + 8 * n
        for start in starts[1:3] if effort else starts[1:2]:
            fmt += f"I{start - end - 4}x{n}d"
            end = start + 8 * n
        self._values = struct.Struct(fmt)
        self._stamp = struct.Struct("<iI")
        self._n, self._at, self.effort = n, starts[0], effort

    def pack(self, stamp_ns: int, position: Sequence[float], velocity: Sequence[float],
             effort: Sequence[float] = ()) -> bytes:
        """The serialised JointState (encapsulation header first) stamped `stamp_ns` after the epoch; each
        sequence one value per joint (`ValueError` otherwise)."""
        n = self._n
        if len(position) != n or len(velocity) != n or len(effort) != (n if self.effort else 0):
            raise ValueError(f"a JointState of {n} joints{' with efforts' if self.effort else ''} takes {n} "
                             f"values each, got {len(position)}, {len(velocity)}, {len(effort)}")
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        buf = self._buf
        try:
            self._stamp.pack_into(buf, 4, sec, nanosec)
            if self.effort:
                self._values.pack_into(buf, self._at, *position, n, *velocity, n, *effort)
            else:
                self._values.pack_into(buf, self._at, *position, n, *velocity)
        except struct.error as err:  # a stamp past int32 seconds, a value that is not a number
            raise ValueError(f"a JointState that does not serialise: {err}") from None
        return bytes(buf)


@dataclass
class JointTrajectoryPoint(IdlStruct, typename=dds_type_name("trajectory_msgs/msg/JointTrajectoryPoint")):
    positions: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    accelerations: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)
    time_from_start: Duration = field(default_factory=Duration)


@dataclass
class JointTrajectory(_FastCdr, typename=dds_type_name("trajectory_msgs/msg/JointTrajectory")):
    """Points for the named joints; a zero `header.stamp` means "start now" to a trajectory controller."""

    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    points: sequence[JointTrajectoryPoint] = field(default_factory=list)

    def _write(self, w: CdrWriter) -> None:
        _write_header(w, self.header)
        w.strings(self.joint_names)
        w.u32(len(self.points))
        for p in self.points:
            w.f64s(p.positions)
            w.f64s(p.velocities)
            w.f64s(p.accelerations)
            w.f64s(p.effort)
            w.i32(p.time_from_start.sec)
            w.u32(p.time_from_start.nanosec)

    @classmethod
    def _read(cls, r: CdrReader) -> "JointTrajectory":
        header, names = _read_header(r), r.strings()
        points = []
        for _ in range(r.u32()):
            positions, velocities, accelerations, effort = r.f64s(), r.f64s(), r.f64s(), r.f64s()
            points.append(JointTrajectoryPoint(positions=positions, velocities=velocities,
                                               accelerations=accelerations, effort=effort,
                                               time_from_start=Duration(sec=r.i32(), nanosec=r.u32())))
        return cls(header=header, joint_names=names, points=points)


@dataclass
class Vector3(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Vector3")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Quaternion")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Transform(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Transform")):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename=dds_type_name("geometry_msgs/msg/TransformStamped")):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename=dds_type_name("tf2_msgs/msg/TFMessage")):
    transforms: sequence[TransformStamped] = field(default_factory=list)


def _write_header(w: CdrWriter, h: Header) -> None:
    w.i32(h.stamp.sec)
    w.u32(h.stamp.nanosec)
    w.string(h.frame_id)


def _read_header(r: CdrReader) -> Header:
    return Header(stamp=Time(sec=r.i32(), nanosec=r.u32()), frame_id=r.string())


#: Each message class -> its ROS 2 type name.
ROS_TYPES: Final[dict[type[IdlStruct], str]] = {
    Time: "builtin_interfaces/msg/Time",
    Duration: "builtin_interfaces/msg/Duration",
    Header: "std_msgs/msg/Header",
    String: "std_msgs/msg/String",
    JointState: "sensor_msgs/msg/JointState",
    JointTrajectoryPoint: "trajectory_msgs/msg/JointTrajectoryPoint",
    JointTrajectory: "trajectory_msgs/msg/JointTrajectory",
    Vector3: "geometry_msgs/msg/Vector3",
    Quaternion: "geometry_msgs/msg/Quaternion",
    Transform: "geometry_msgs/msg/Transform",
    TransformStamped: "geometry_msgs/msg/TransformStamped",
    TFMessage: "tf2_msgs/msg/TFMessage",
}


def ros_type_name(msg_type: type[IdlStruct]) -> str:
    """The ROS 2 name (`sensor_msgs/msg/JointState`) of one of this module's message classes."""
    try:
        return ROS_TYPES[msg_type]
    except KeyError:
        raise ValueError(f"{msg_type.__name__} is not one of app.ros2.messages' ROS 2 messages; they are: "
                         f"{', '.join(t.__name__ for t in ROS_TYPES)}") from None
