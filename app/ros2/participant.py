"""A ROS 2 participant without ROS: one Cyclone DDS domain participant, its writers and readers by ROS 2 name.

    with Participant(domain_id(), namespace="/") as p:
        states = p.reader("joint_states", JointState, SYSTEM_DEFAULT)
        commands = p.writer("joint_trajectory_controller/joint_trajectory", JointTrajectory, SYSTEM_DEFAULT)
        commands.write(JointTrajectory(...))
        latest = states.take_latest()          # (message, sample info) or None, never blocks

The domain is ROS 2's: `ROS_DOMAIN_ID` (0 when unset) unless a setting gives it. Which network Cyclone uses
is its configuration's business, as for every ROS 2 node running rmw_cyclonedds: `CYCLONEDDS_URI` (a file or
XML), or the `config` given here. `LOOPBACK_CONFIG` is the one embody ships: the loopback interface only, no
multicast, peers found by unicast on 127.0.0.1 (tests, benchmarks, and the stand-in robot on one machine).

The names are resolved as a node in `namespace` resolves them (`app.ros2.names`); the endpoints' QoS is
`app.ros2.qos`'s. Endpoints live until the participant is closed.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Final, Generic, TypeVar

from cyclonedds._clayer import ddspy_write  # what DataWriter.write calls with the serialised bytes
from cyclonedds.core import DDSException, Entity, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.core import InstanceState as DdsInstanceState
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.internal import SampleInfo
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from app.core.errors import EmbodyError
from app.ros2 import names
from app.ros2.messages import ros_type_name
from app.ros2.qos import QosProfile

#: ROS 2's variable for the domain, and the largest id whose ports Cyclone's default port mapping allows.
DOMAIN_ENV: Final = "ROS_DOMAIN_ID"
MAX_DOMAIN_ID: Final = 232
#: Cyclone DDS on the loopback interface only (no multicast): `CYCLONEDDS_URI=file://<this path>`.
LOOPBACK_CONFIG: Final = Path(__file__).with_name("cyclonedds-loopback.xml")

M = TypeVar("M", bound=IdlStruct)


class Ros2Error(EmbodyError):
    """Joining the ROS 2 graph failed: the message says what (a bad domain id, a refused config, ...)."""


def domain_id(setting: int | None = None, env: Mapping[str, str] = os.environ) -> int:
    """The ROS 2 domain: `setting` when given, else `ROS_DOMAIN_ID` (unset or empty: 0), checked to be 0-232."""
    if setting is None:
        raw = env.get(DOMAIN_ENV, "").strip()
        if not raw:
            return 0
        try:
            setting = int(raw)
        except ValueError:
            raise Ros2Error(f"{DOMAIN_ENV}={raw!r} is not a whole number (0-{MAX_DOMAIN_ID})") from None
    if not 0 <= setting <= MAX_DOMAIN_ID:
        raise Ros2Error(f"ROS 2 domain id {setting} is outside 0-{MAX_DOMAIN_ID}")
    return setting


def loopback_uri() -> str:
    """`CYCLONEDDS_URI`'s value for the shipped loopback configuration."""
    return LOOPBACK_CONFIG.resolve().as_uri()


class _Domains:
    """The domains this process made with a configuration of its own: Cyclone takes one per domain id and
    process, so participants with the same configuration share it (counted) and another configuration is refused."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._held: dict[int, tuple[str, Domain, int]] = {}

    def take(self, domain: int, config: str) -> None:
        with self._lock:
            held = self._held.get(domain)
            if held is not None:
                if held[0] != config:
                    raise Ros2Error(f"DDS domain {domain} already runs with another configuration in this process")
                self._held[domain] = (config, held[1], held[2] + 1)
                return
            try:
                made = Domain(domain, config)
            except DDSException as err:
                raise Ros2Error(f"DDS domain {domain} cannot take the configuration given ({err}); is a "
                                "participant without it already on this domain in this process?") from None
            self._held[domain] = (config, made, 1)

    def give_back(self, domain: int) -> None:
        with self._lock:
            config, made, count = self._held[domain]
            if count > 1:
                self._held[domain] = (config, made, count - 1)
            else:
                del self._held[domain]
                _delete(made)


_DOMAINS = _Domains()


def _delete(entity: Entity | None) -> None:
    """Delete a DDS entity now rather than when the garbage collector gets to it (idempotent)."""
    if entity is not None:
        entity.__del__()


class Writer(Generic[M]):
    """One DDS writer of a ROS 2 topic."""

    def __init__(self, writer: DataWriter, topic: str) -> None:
        self._writer = writer
        self.topic = topic  # the ROS 2 name, fully qualified

    def write(self, msg: M) -> None:
        """Publish `msg`; `Ros2Error` when DDS refuses it."""
        try:
            self._writer.write(msg)
        except DDSException as err:
            raise Ros2Error(f"writing {self.topic} failed: {err}") from None

    def write_serialized(self, data: bytes | bytearray) -> None:
        """Publish a message already serialised as plain CDR with its encapsulation header, its length a whole
        number of 4 bytes (what `DataWriter.write` hands Cyclone after serialising); `Ros2Error` when refused."""
        ret = ddspy_write(self._writer._ref, data)
        if ret < 0:
            raise Ros2Error(f"writing {self.topic} failed: {DDSException(ret, 'write')}")

    def matched(self) -> int:
        """Readers matched now (0: nobody receives what is written)."""
        return len(self._writer.get_matched_subscriptions())


class Reader(Generic[M]):
    """One DDS reader of a ROS 2 topic: non-blocking takes, and a wait for data."""

    def __init__(self, participant: DomainParticipant, reader: DataReader, topic: str) -> None:
        self._reader = reader
        self.topic = topic
        self.malformed = 0  # batches dropped because a message in them did not deserialise
        self._condition = ReadCondition(reader, SampleState.Any | ViewState.Any | DdsInstanceState.Any)
        self._waitset = WaitSet(participant)
        self._waitset.attach(self._condition)

    def take(self, n: int = 64) -> list[tuple[M, SampleInfo]]:
        """Up to `n` received messages with their sample info, oldest first (the reader forgets them). A batch
        holding a message that does not deserialise is dropped whole and counted in `malformed`."""
        out = []
        try:
            samples = self._reader.take(N=n)
        except DDSException as err:
            raise Ros2Error(f"reading {self.topic} failed: {err}") from None
        except Exception:  # noqa: BLE001 - what the peer sent does not parse: not this process's fault
            self.malformed += 1
            return out
        for sample in samples:
            info = sample.sample_info
            if info.valid_data:  # not a lifecycle notification (a writer gone)
                out.append((sample, info))
        return out

    def take_latest(self) -> tuple[M, SampleInfo] | None:
        """The newest message received since the last take, or None; older ones are dropped."""
        taken = self.take()
        return taken[-1] if taken else None

    def take_newest_alive(self) -> M | None:
        """The newest message since the last take, unless its writer has gone since (what a vanished peer left
        in the reader is not news); None when there is none."""
        latest = self.take_latest()
        if latest is None or latest[1].instance_state != DdsInstanceState.Alive:
            return None
        return latest[0]

    def wait(self, timeout_s: float) -> bool:
        """Block until a message (or a writer's lifecycle change) is there to take, at most `timeout_s`."""
        return self._waitset.wait(max(0, int(timeout_s * 1e9))) > 0

    def matched(self) -> int:
        """Writers matched now."""
        return len(self._reader.get_matched_publications())

    def _close(self) -> None:
        self._waitset.detach(self._condition)
        for entity in (self._waitset, self._condition, self._reader):
            _delete(entity)


class Participant:
    """A domain participant resolving ROS 2 names in `namespace`, as a node there would."""

    def __init__(self, domain: int, *, namespace: str = "/", config: str | None = None) -> None:
        """Join `domain`; `config` is Cyclone XML or a file URI for this domain (None: `CYCLONEDDS_URI`)."""
        self.domain_id = domain_id(domain)
        self.namespace = names.namespace(namespace)
        self._config = config
        if config is not None:
            _DOMAINS.take(self.domain_id, config)
        try:
            self._dp = DomainParticipant(self.domain_id)
        except DDSException as err:
            if config is not None:
                _DOMAINS.give_back(self.domain_id)
            raise Ros2Error(f"joining DDS domain {self.domain_id} failed ({err}); check CYCLONEDDS_URI or the "
                            "configuration given") from None
        self._topics: dict[str, Topic] = {}
        self._readers: list[Reader] = []
        self._writers: list[Writer] = []
        self.closed = False

    def _topic(self, name: str, msg_type: type[IdlStruct]) -> tuple[Topic, str]:
        full = names.fully_qualified(name, self.namespace)
        wire = names.TOPIC_PREFIX + full
        topic = self._topics.get(wire)
        if topic is None:
            topic = self._topics[wire] = Topic(self._dp, wire, msg_type)
        elif topic.data_type is not msg_type:
            raise Ros2Error(f"{full} is already a {ros_type_name(topic.data_type)} topic here, not "
                            f"{ros_type_name(msg_type)}")
        return topic, full

    def writer(self, name: str, msg_type: type[M], profile: QosProfile) -> Writer[M]:
        self._require_open()
        topic, full = self._topic(name, msg_type)
        w: Writer[M] = Writer(DataWriter(self._dp, topic, qos=profile.writer_qos(msg_type)), full)
        self._writers.append(w)
        return w

    def reader(self, name: str, msg_type: type[M], profile: QosProfile) -> Reader[M]:
        self._require_open()
        topic, full = self._topic(name, msg_type)
        r: Reader[M] = Reader(self._dp, DataReader(self._dp, topic, qos=profile.reader_qos(msg_type)), full)
        self._readers.append(r)
        return r

    def _require_open(self) -> None:
        if self.closed:
            raise Ros2Error("this ROS 2 participant is closed")

    def close(self) -> None:
        """Leave the graph: every endpoint and the participant are deleted (peers see them go); idempotent."""
        if self.closed:
            return
        self.closed = True
        for r in self._readers:
            r._close()
        for w in self._writers:
            _delete(w._writer)
        for t in self._topics.values():
            _delete(t)
        _delete(self._dp)
        if self._config is not None:
            _DOMAINS.give_back(self.domain_id)
        self._readers.clear()
        self._writers.clear()
        self._topics.clear()

    def __enter__(self) -> Participant:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
