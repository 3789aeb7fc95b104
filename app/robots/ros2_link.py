"""Where a ROS 2 arm is on the graph (`Ros2ArmConfig`, from `Settings.ros2_*`) and its two topics (`DdsLink`).

`Ros2Arm` (`app.robots.ros2_driver`) talks to the arm through a `Ros2Link`: the newest `/joint_states`, one
trajectory sent, the peers matched. `DdsLink` is that over Cyclone DDS (`app.ros2`): a participant of its own,
the state reader with the reliability and depth of the settings, and a reliable command writer, which ROS 2's
reliable and best-effort subscriptions both match. A test hands `Ros2Arm` a link of its own instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from app.core.config import Settings, parse_bounds
from app.ros2.messages import JointState, JointTrajectory
from app.ros2.participant import Participant, domain_id, loopback_uri
from app.ros2.qos import QosProfile, Reliability


@dataclass(frozen=True)
class Ros2ArmConfig:
    """Where the arm is on the ROS 2 graph and the link's safety bounds (`Settings.ros2_*`)."""

    domain_id: int | None = None  # None: ROS_DOMAIN_ID, else 0
    namespace: str = "/"
    command_topic: str = "joint_trajectory_controller/joint_trajectory"
    state_topic: str = "joint_states"
    joint_prefix: str = ""  # ros2_kortex's prefix:= before joint_1..joint_7
    state_reliability: Reliability = "reliable"
    history_depth: int = 1
    stale_timeout: float = 0.1  # s
    following_error: tuple[float, ...] = (0.5,)  # rad: one bound for all joints, or one per joint
    time_from_start_ticks: float = 1.0  # each point's time_from_start, in servo ticks (1-2)
    dds_config: str | None = None  # Cyclone XML or a file URI for this participant (None: CYCLONEDDS_URI)

    @classmethod
    def from_settings(cls, s: Settings) -> Ros2ArmConfig:
        return cls(domain_id=s.ros2_domain_id, namespace=s.ros2_namespace, command_topic=s.ros2_command_topic,
                   state_topic=s.ros2_state_topic, joint_prefix=s.ros2_joint_prefix,
                   state_reliability=s.ros2_state_reliability, history_depth=s.ros2_history_depth,
                   stale_timeout=s.ros2_stale_timeout,
                   following_error=parse_bounds(s.ros2_following_error, "ros2_following_error"),
                   time_from_start_ticks=s.ros2_time_from_start_ticks,
                   dds_config=loopback_uri() if s.ros2_loopback else None)


class Ros2Link(Protocol):
    """The two topics of the arm (DDS in `DdsLink`; a test may hand in its own)."""

    state_topic: str  # fully qualified
    command_topic: str

    def take_state(self) -> JointState | None:
        """The newest JointState since the last call, or None (never blocks)."""

    def send(self, msg: JointTrajectory) -> None:
        """Publish one trajectory (`Ros2Error` when refused)."""

    def peers(self) -> dict[str, int]:
        """{"state_publishers": n, "command_subscribers": n} matched now."""

    def close(self) -> None: ...


class DdsLink:
    """The arm's topics on a Cyclone DDS participant of its own."""

    def __init__(self, config: Ros2ArmConfig) -> None:
        self._p = Participant(domain_id(config.domain_id), namespace=config.namespace, config=config.dds_config)
        try:
            self._states = self._p.reader(config.state_topic, JointState,
                                          QosProfile(config.state_reliability, config.history_depth))
            # reliable: ROS 2's reliable and best-effort subscriptions both match it
            self._commands = self._p.writer(config.command_topic, JointTrajectory,
                                            QosProfile("reliable", config.history_depth))
        except BaseException:
            self._p.close()
            raise
        self.state_topic = self._states.topic
        self.command_topic = self._commands.topic

    def take_state(self) -> JointState | None:
        return self._states.take_newest_alive()

    def send(self, msg: JointTrajectory) -> None:
        self._commands.write(msg)

    def peers(self) -> dict[str, int]:
        return {"state_publishers": self._states.matched(), "command_subscribers": self._commands.matched()}

    def close(self) -> None:
        self._p.close()
