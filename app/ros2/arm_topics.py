"""An arm's own topics on the ROS 2 graph: `/joint_states` and the URDF latched on `/robot_description`.

What ros2_control's joint_state_broadcaster and robot_state_publisher give a ROS 2 arm, so RViz, Foxglove's
ROS 2 bridge and robot_state_publisher itself show it:

- `latch_robot_description`: `std_msgs/String` with the URDF, reliable, transient local, depth 1 (the
  `LATCHED` profile, robot_state_publisher's): a subscriber that joins later still gets it;
- `ArmPublisher`: a participant of its own with that latch, and `sensor_msgs/JointState` on `joint_states`
  with ros2_control's QoS (`SYSTEM_DEFAULT`: reliable, keep last 1, volatile; ROS 2's reliable and best-effort
  subscriptions both match it), one message per `publish`, serialised through `PackedJointStates`.

`ros_urdf` is a URDF file's text with its meshes' paths made absolute `file://` URIs: RViz and Foxglove
resolve a mesh by URI (`package://`, `file://`), never against the folder of a file they were not given.

Both names are relative, so they resolve in the participant's namespace (`/arm1/joint_states`) as a node's
would. `embody serve --ros2-publish` runs an `ArmPublisher` in the servo loop's process
(`app.servo.process`); the stand-in robot (`app.robots.ros2_standin`) latches its URDF with the same call.
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Final

from app.core.config import Settings
from app.ros2.messages import JointState, PackedJointStates, String
from app.ros2.participant import Participant, Writer, domain_id, loopback_uri
from app.ros2.qos import LATCHED, SYSTEM_DEFAULT

JOINT_STATES_TOPIC: Final = "joint_states"
ROBOT_DESCRIPTION_TOPIC: Final = "robot_description"


_MESH_FILENAME = re.compile(r'(<mesh\b[^>]*?\bfilename=")([^"]*)(")')


def ros_urdf(path: Path) -> str:
    """The URDF at `path` with every mesh filename that is a path (relative to the file's folder, or absolute)
    made an absolute `file://` URI; URIs (`package://`, `file://`, `http://`) and everything else unchanged."""
    folder = path.resolve().parent

    def absolute(m: re.Match[str]) -> str:
        name = m.group(2)
        if "://" in name:
            return m.group(0)
        return m.group(1) + (folder / name).resolve().as_uri() + m.group(3)

    return _MESH_FILENAME.sub(absolute, path.read_text())


def latch_robot_description(participant: Participant, urdf: str) -> Writer[String]:
    """Publish `urdf` on `robot_description`, latched (module docstring); the writer keeps it while it lives."""
    writer = participant.writer(ROBOT_DESCRIPTION_TOPIC, String, LATCHED)
    writer.write(String(data=urdf))
    return writer


class ArmPublisher:
    """One arm's `joint_states` and latched `robot_description` on a participant of its own (module docstring).

    `publish(t, q, dq, tau)` sends one JointState of the joints `joint_names`, in that order, stamped with `t`
    (s on the monotonic clock, a `RobotState.t`) moved onto the wall clock, which is ROS 2's time; the efforts
    when `tau` is given, else none. Not thread-safe: one thread publishes."""

    def __init__(self, joint_names: Sequence[str], urdf: str, *, domain: int | None = None, namespace: str = "/",
                 dds_config: str | None = None) -> None:
        self.joint_names = tuple(joint_names)
        self._packed = {False: PackedJointStates(self.joint_names, effort=False),
                        True: PackedJointStates(self.joint_names, effort=True)}
        self._p = Participant(domain_id(domain), namespace=namespace, config=dds_config)
        try:
            self._description = latch_robot_description(self._p, urdf)
            self._states: Writer[JointState] = self._p.writer(JOINT_STATES_TOPIC, JointState, SYSTEM_DEFAULT)
        except BaseException:
            self._p.close()
            raise
        self.topics = (self._states.topic, self._description.topic)  # fully qualified
        self.domain_id = self._p.domain_id
        self.published = 0

    @classmethod
    def from_settings(cls, settings: Settings, joint_names: Sequence[str], urdf: str) -> ArmPublisher:
        """Where the other `ros2_*` settings put a participant: `ros2_domain_id` (else ROS_DOMAIN_ID),
        `ros2_namespace`, and loopback only with `ros2_loopback` (else CYCLONEDDS_URI's network)."""
        return cls(joint_names, urdf, domain=settings.ros2_domain_id, namespace=settings.ros2_namespace,
                   dds_config=loopback_uri() if settings.ros2_loopback else None)

    def publish(self, t: float, q: Sequence[float], dq: Sequence[float], tau: Sequence[float] | None = None) -> None:
        """One JointState (class docstring); `Ros2Error` when DDS refuses it, `ValueError` for the wrong
        number of values."""
        stamp_ns = time.time_ns() - time.monotonic_ns() + round(t * 1e9)
        packed = self._packed[tau is not None]
        self._states.write_serialized(packed.pack(stamp_ns, _floats(q), _floats(dq),
                                                  () if tau is None else _floats(tau)))
        self.published += 1

    def subscribers(self) -> int:
        """Readers of `joint_states` matched now."""
        return self._states.matched()

    def close(self) -> None:
        """Leave the graph (the latched description goes with the participant); idempotent."""
        self._p.close()

    def __enter__(self) -> ArmPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _floats(values: Sequence[float]) -> Sequence[float]:
    """A numpy array as a list (struct packs a list's floats without a numpy scalar per value)."""
    tolist = getattr(values, "tolist", None)
    return tolist() if tolist is not None else values
