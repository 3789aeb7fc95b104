"""A ROS 2 subscriber built from ROS 2's own message definitions, with none of embody's ROS 2 code: the reader
the live tests check `--ros2-publish` with.

`RosbagsSubscriber` makes its DDS type from rosbags' ROS 2 Jazzy type store (each field of the `.msg`
definitions, nested types included, as cyclonedds types under the DDS type name rmw_cyclonedds gives them:
`sensor_msgs::msg::dds_::JointState_`), subscribes on the topic's DDS name (`rt/...`) with the QoS set by hand,
takes the samples as raw bytes off the wire and decodes them with rosbags' CDR deserialiser. So what it reads is
what a ROS 2 node would read: if embody's layout or type name were wrong, it would match nothing or decode
garbage. It uses the loopback settings of `tests.ros2.loopback` (imported first).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cache
from typing import Any

from cyclonedds._clayer import ddspy_take
from cyclonedds.core import InstanceState, SampleState, ViewState
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct, make_idl_struct
from cyclonedds.idl import types as t
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import Nodetype

from tests.ros2.loopback import DOMAIN

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
ANY = SampleState.Any | ViewState.Any | InstanceState.Any
_BASE = {"bool": bool, "byte": t.uint8, "char": t.uint8, "int8": t.int8, "uint8": t.uint8, "int16": t.int16,
         "uint16": t.uint16, "int32": t.int32, "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64,
         "float32": t.float32, "float64": t.float64, "string": str}


@cache
def idl_type(ros_name: str) -> type[IdlStruct]:
    """The cyclonedds type of the ROS 2 message `pkg/msg/Name`, from rosbags' definition of it."""
    pkg, _, name = ros_name.split("/")
    fields = {fname: _field(node) for fname, node in TYPESTORE.fielddefs[ros_name][1]}
    return make_idl_struct(name, f"{pkg}::msg::dds_::{name}_", fields)


def _field(node: tuple[Any, Any]) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:
        return _BASE[detail[0]]
    if kind == Nodetype.NAME:
        return idl_type(detail)
    if kind == Nodetype.SEQUENCE:
        return t.sequence[_field(detail[0])]
    raise NotImplementedError(f"no cyclonedds form here for {node}")


@dataclass(frozen=True)
class Received:
    msg: Any  # rosbags' message dataclass
    taken_ns: int  # time.time_ns() when it was taken
    source_ns: int  # the writer's timestamp (its wall clock when it wrote it)
    raw: bytes


class RosbagsSubscriber:
    """One subscription (module docstring). `transient_local`: a late joiner gets what a latched writer kept."""

    def __init__(self, dds_topic: str, ros_type: str, *, reliable: bool = True, transient_local: bool = False,
                 depth: int = 10_000) -> None:
        self.ros_type = ros_type
        self._dp = DomainParticipant(DOMAIN)
        qos = Qos(Policy.Reliability.Reliable(max_blocking_time=10**8) if reliable else Policy.Reliability.BestEffort,
                  Policy.History.KeepLast(depth), Policy.DataRepresentation(use_cdrv0_representation=True),
                  Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile)
        self._reader = DataReader(self._dp, Topic(self._dp, dds_topic, idl_type(ros_type)), qos=qos)
        self.received: list[Received] = []

    def poll(self) -> list[Received]:
        """What arrived since the last poll (also appended to `received`)."""
        got: list[Received] = []
        while True:
            now = time.time_ns()
            taken = ddspy_take(self._reader._ref, ANY, 256)
            got += [Received(TYPESTORE.deserialize_cdr(bytes(data), self.ros_type), now, info.source_timestamp,
                             bytes(data)) for data, info in taken if info.valid_data]
            if len(taken) < 256:
                break
        self.received.extend(got)
        return got

    def writers(self) -> int:
        return len(self._reader.get_matched_publications())

    def close(self) -> None:
        for entity in (self._reader, self._dp):
            entity.__del__()

    def __enter__(self) -> RosbagsSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
