"""ROS 2's QoS profiles as Cyclone DDS QoS, set the way `rmw_cyclonedds_cpp` sets them for a ROS 2 node.

A `QosProfile` is the part of a ROS 2 profile that decides matching and delivery: reliability, history depth
(keep-last) and durability. The profiles ROS 2 names:

- `SYSTEM_DEFAULT`: what `rclcpp::SystemDefaultsQoS()` becomes under Cyclone DDS: reliable, keep last 1,
  volatile. ros2_control's joint_state_broadcaster publishes `/joint_states` with it and the
  joint_trajectory_controller subscribes to its `~/joint_trajectory` with it.
- `DEFAULT`: `rmw_qos_profile_default`, reliable, keep last 10, volatile (`create_publisher(topic, 10)`).
- `SENSOR_DATA`: `rmw_qos_profile_sensor_data`, best effort, keep last 5, volatile.
- `LATCHED`: reliable, keep last 1, transient local: a late subscriber still gets the last message
  (robot_state_publisher's `/robot_description`).

Matching follows DDS's request-offered rule: a reliable writer matches reliable and best-effort readers, a
best-effort writer only best-effort ones; a transient-local writer matches volatile and transient-local
readers. So embody's writers are reliable (every ROS 2 reader matches them) and each reader asks for what its
setting says.

On every endpoint, as rmw_cyclonedds does: plain CDR (XCDR1, the only representation ROS 2's Cyclone layer
accepts), no autodispose on writers, and the type's hash in USER_DATA (`typehash=RIHS01_...;`), which ROS 2
tools show (`ros2 topic info -v`). The hashes come from rosbags' ROS 2 Jazzy type store.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Final, Literal

from cyclonedds.idl import IdlStruct
from cyclonedds.qos import Policy, Qos
from cyclonedds.util import duration

from app.ros2.messages import ros_type_name

Reliability = Literal["reliable", "best_effort"]
Durability = Literal["volatile", "transient_local"]

#: How long a reliable writer may block on a full history before `write` fails (keep-last writers replace
#: their oldest sample instead, so this bounds only a pathological case).
MAX_BLOCKING: Final = duration(milliseconds=10)


@dataclass(frozen=True)
class QosProfile:
    reliability: Reliability = "reliable"
    depth: int = 10  # keep last this many samples
    durability: Durability = "volatile"

    def __post_init__(self) -> None:
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability must be 'reliable' or 'best_effort', not {self.reliability!r}")
        if self.durability not in ("volatile", "transient_local"):
            raise ValueError(f"durability must be 'volatile' or 'transient_local', not {self.durability!r}")
        if not 1 <= self.depth <= 10_000:
            raise ValueError(f"history depth must be 1 to 10000, not {self.depth}")

    def _policies(self) -> list:
        policies = [
            Policy.Reliability.Reliable(max_blocking_time=MAX_BLOCKING) if self.reliability == "reliable"
            else Policy.Reliability.BestEffort,
            Policy.History.KeepLast(depth=self.depth),
            Policy.DataRepresentation(use_cdrv0_representation=True),
        ]
        if self.durability == "transient_local":
            policies.append(Policy.Durability.TransientLocal)
        else:
            policies.append(Policy.Durability.Volatile)
        return policies

    def writer_qos(self, msg_type: type[IdlStruct]) -> Qos:
        """A writer's QoS for messages of `msg_type` (one of `app.ros2.messages`)."""
        policies = self._policies()
        policies.append(Policy.WriterDataLifecycle(autodispose=False))
        policies.append(Policy.Userdata(data=type_hash_user_data(msg_type)))
        if self.durability == "transient_local":  # what is kept for late readers: the history itself
            policies.append(Policy.DurabilityService(
                cleanup_delay=0, history=Policy.History.KeepLast(depth=self.depth), max_samples=-1,
                max_instances=-1, max_samples_per_instance=-1))
        return Qos(*policies)

    def reader_qos(self, msg_type: type[IdlStruct]) -> Qos:
        """A reader's QoS for messages of `msg_type`."""
        return Qos(*self._policies(), Policy.Userdata(data=type_hash_user_data(msg_type)))


SYSTEM_DEFAULT: Final = QosProfile("reliable", 1, "volatile")
DEFAULT: Final = QosProfile("reliable", 10, "volatile")
SENSOR_DATA: Final = QosProfile("best_effort", 5, "volatile")
LATCHED: Final = QosProfile("reliable", 1, "transient_local")


@cache
def type_hash(msg_type: type[IdlStruct]) -> str:
    """The ROS 2 type hash (`RIHS01_<64 hex>`, REP 2011) of one of `app.ros2.messages`' types."""
    from rosbags.typesys import Stores, get_typestore  # 0.3 s to load: only when an endpoint is made

    return get_typestore(Stores.ROS2_JAZZY).hash_rihs01(ros_type_name(msg_type))


def type_hash_user_data(msg_type: type[IdlStruct]) -> bytes:
    """USER_DATA as rmw_dds_common writes it: `typehash=RIHS01_...;`."""
    return f"typehash={type_hash(msg_type)};".encode()
