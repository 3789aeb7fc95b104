"""A DDS peer in a process of its own that handles raw bytes, as a ROS 2 node's rmw layer does, for the wire tests.

    python -m tests.ros2.raw_peer capture TOPIC MSGCLASS N    # print {"samples": [hex, ...], "writers": [...]}
    python -m tests.ros2.raw_peer send TOPIC MSGCLASS HEX...  # write these serialised messages, one each

`capture` takes what arrives exactly as it came off the wire (cyclonedds' raw take, no deserialisation) and
lists the writers it discovered on the topic (DDS topic and type names, QoS) from DDS's built-in topics;
`send` writes bytes it is given (rosbags' serialisation) without embody's types touching them. Both use DDS
alone (QoS set by hand: reliable, keep last 100, XCDR1) and the loopback settings of `tests.ros2.loopback`.
"""

from __future__ import annotations

import json
import sys
import time

from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import InstanceState, SampleState, ViewState
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from app.ros2 import messages
from tests.ros2.loopback import DOMAIN

QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=10**8), Policy.History.KeepLast(100),
          Policy.DataRepresentation(use_cdrv0_representation=True))
ANY = SampleState.Any | ViewState.Any | InstanceState.Any


def capture(topic: str, msg_class: str, n: int, timeout: float = 60.0) -> dict:
    dp = DomainParticipant(DOMAIN)
    reader = DataReader(dp, Topic(dp, topic, getattr(messages, msg_class)), qos=QOS)
    endpoints = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    print("ready", flush=True)
    samples: list[str] = []
    writers: dict[str, dict] = {}
    end = time.monotonic() + timeout
    while len(samples) < n and time.monotonic() < end:
        for data, info in ddspy_take(reader._ref, ANY, 64):
            if info.valid_data:
                samples.append(bytes(data).hex())
        for e in endpoints.take(N=64):
            if getattr(e, "topic_name", None) == topic:
                writers[str(e.key)] = _endpoint(e)
        time.sleep(0.002)
    return {"samples": samples, "writers": list(writers.values())}


def _endpoint(e) -> dict:
    qos = e.qos
    user = qos[Policy.Userdata].data.decode() if Policy.Userdata in qos else ""
    rel = qos[Policy.Reliability]
    rep = qos[Policy.DataRepresentation] if Policy.DataRepresentation in qos else None  # noqa: SIM401 (no get)
    return {"topic": e.topic_name, "type": e.type_name, "user_data": user,
            "reliable": isinstance(rel, Policy.Reliability.Reliable),
            "xcdr1_only": rep is not None and rep.use_cdrv0_representation and not rep.use_xcdrv2_representation}


def send(topic: str, msg_class: str, payloads: list[str], timeout: float = 60.0) -> None:
    dp = DomainParticipant(DOMAIN)
    writer = DataWriter(dp, Topic(dp, topic, getattr(messages, msg_class)), qos=QOS)
    end = time.monotonic() + timeout
    while not writer.get_matched_subscriptions() and time.monotonic() < end:
        time.sleep(0.01)
    for hex_bytes in payloads:
        ddspy_write(writer._ref, bytes.fromhex(hex_bytes))
    time.sleep(1.0)  # let a reliable reader get everything before the writer goes


if __name__ == "__main__":
    mode, topic_name, cls = sys.argv[1:4]
    if mode == "capture":
        print(json.dumps(capture(topic_name, cls, int(sys.argv[4]))), flush=True)
    else:
        send(topic_name, cls, sys.argv[4:])
