"""embody's participant on real DDS (loopback), against peers that are not embody's.

- What embody's writer puts on the wire, captured raw in another process, deserialises with rosbags to the
  values written; the writer is announced as ROS 2 announces one (`rt/` topic, `::msg::dds_::` type name,
  the type hash in USER_DATA, plain CDR, reliable).
- What rosbags serialises, sent raw from another process, embody's reader reads.
- QoS matching as ROS 2 users rely on it: a reliable writer reaches reliable and best-effort readers, a
  best-effort writer no reliable one; a latched (transient-local) topic reaches a reader that joins late.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
from rosbags.typesys import Stores, get_typestore

from app.ros2.messages import Header, JointState, JointTrajectory, String, Time
from app.ros2.participant import Participant
from app.ros2.qos import LATCHED, SENSOR_DATA, SYSTEM_DEFAULT, QosProfile, type_hash
from tests.ros2.loopback import DOMAIN, NAMESPACE

STORE = get_typestore(Stores.ROS2_JAZZY)


def _wait(condition, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def _peer(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.ros2.raw_peer", *args], stdout=subprocess.PIPE, text=True)


def _joint_state(i: int) -> JointState:
    return JointState(header=Header(stamp=Time.from_ns(1_700_000_000_000_000_000 + i), frame_id="base_link"),
                      name=["joint_1", "joint_2", "gripper"], position=[0.5 * i, -1.25, 3.0],
                      velocity=[0.0, 0.1, -0.2], effort=[])


def test_what_embody_writes_is_on_the_wire_as_ros2_puts_it_and_rosbags_reads_it():
    topic = f"rt{NAMESPACE}/joint_states"
    peer = _peer("capture", topic, "JointState", "3")
    assert peer.stdout.readline().strip() == "ready"
    with Participant(DOMAIN, namespace=NAMESPACE) as p:
        # keep 10: a sample written before the peer has matched this writer in turn is resent, not replaced
        w = p.writer("joint_states", JointState, QosProfile("reliable", 10))
        assert _wait(lambda: w.matched() == 1)
        sent = [_joint_state(i) for i in range(3)]
        for msg in sent:
            w.write(msg)
        out = json.loads(peer.communicate(timeout=60)[0])
    assert len(out["samples"]) == 3
    for raw, msg in zip(out["samples"], sent, strict=True):
        wire = bytes.fromhex(raw)
        assert wire[:2] == b"\x00\x01"  # CDR_LE, the encapsulation ROS 2 writes and reads
        ros = STORE.deserialize_cdr(wire, "sensor_msgs/msg/JointState")
        assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert ros.header.frame_id == "base_link"
        assert ros.name == msg.name
        assert ros.position.tolist() == msg.position and ros.velocity.tolist() == msg.velocity
        assert ros.effort.size == 0
    (writer,) = out["writers"]
    assert writer["topic"] == topic
    assert writer["type"] == "sensor_msgs::msg::dds_::JointState_"
    assert writer["user_data"] == f"typehash={type_hash(JointState)};"
    assert writer["reliable"] and writer["xcdr1_only"]


def test_what_rosbags_serialises_embody_reads():
    ros_type = STORE.types["trajectory_msgs/msg/JointTrajectory"]
    point = STORE.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    stamp = STORE.types["builtin_interfaces/msg/Time"]
    dur = STORE.types["builtin_interfaces/msg/Duration"]
    header = STORE.types["std_msgs/msg/Header"]
    empty = np.array([], dtype=np.float64)
    msgs = [ros_type(header=header(stamp=stamp(sec=i, nanosec=7), frame_id=""),
                     joint_names=[f"joint_{j}" for j in range(1, 8)],
                     points=[point(positions=np.arange(7, dtype=np.float64) * (i + 1), velocities=empty,
                                   accelerations=empty, effort=empty, time_from_start=dur(sec=0, nanosec=4_000_000))])
            for i in range(3)]
    payloads = []
    for m in msgs:
        raw = bytes(STORE.serialize_cdr(m, "trajectory_msgs/msg/JointTrajectory"))
        payloads.append((raw + b"\0" * (-len(raw) % 4)).hex())
    with Participant(DOMAIN, namespace=NAMESPACE) as p:
        r = p.reader("joint_trajectory_controller/joint_trajectory", JointTrajectory, QosProfile("reliable", 10))
        peer = _peer("send", f"rt{NAMESPACE}/joint_trajectory_controller/joint_trajectory", "JointTrajectory",
                     *payloads)
        got: list[JointTrajectory] = []
        assert _wait(lambda: got.extend(m for m, _ in r.take()) or len(got) >= 3, timeout=60)
        peer.wait(timeout=60)
    for i, m in enumerate(got):
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (i, 7)
        assert m.joint_names == [f"joint_{j}" for j in range(1, 8)]
        assert m.points[0].positions == [float(k * (i + 1)) for k in range(7)]
        assert m.points[0].time_from_start.nanosec == 4_000_000


def test_a_reliable_writer_reaches_reliable_and_best_effort_readers_a_best_effort_one_only_best_effort():
    with Participant(DOMAIN, namespace=NAMESPACE) as a, Participant(DOMAIN, namespace=NAMESPACE) as b:
        reliable_w = a.writer("qos_reliable", String, SYSTEM_DEFAULT)
        best_w = a.writer("qos_best", String, SENSOR_DATA)
        readers = {(t, prof): b.reader(t, String, prof) for t in ("qos_reliable", "qos_best")
                   for prof in (SYSTEM_DEFAULT, SENSOR_DATA)}
        assert _wait(lambda: reliable_w.matched() == 2 and best_w.matched() == 1)
        time.sleep(0.3)  # time for a match that should not happen
        assert best_w.matched() == 1  # the reliable reader is not matched: it asked for more than offered
        assert readers[("qos_best", SYSTEM_DEFAULT)].matched() == 0
        reliable_w.write(String(data="r"))
        best_w.write(String(data="b"))
        assert _wait(lambda: bool(readers[("qos_reliable", SYSTEM_DEFAULT)].take()))
        assert _wait(lambda: bool(readers[("qos_reliable", SENSOR_DATA)].take()))
        assert _wait(lambda: bool(readers[("qos_best", SENSOR_DATA)].take()))


def test_a_latched_topic_reaches_a_reader_that_joins_later_and_a_volatile_one_does_not():
    with Participant(DOMAIN, namespace=NAMESPACE) as a:
        latched = a.writer("robot_description_test", String, LATCHED)
        volatile = a.writer("volatile_test", String, SYSTEM_DEFAULT)
        latched.write(String(data="<robot/>"))
        volatile.write(String(data="gone"))
        with Participant(DOMAIN, namespace=NAMESPACE) as late:
            r = late.reader("robot_description_test", String, LATCHED)
            v = late.reader("volatile_test", String, SYSTEM_DEFAULT)
            got: list[str] = []
            assert _wait(lambda: got.extend(m.data for m, _ in r.take()) or bool(got))
            assert got == ["<robot/>"]
            assert _wait(lambda: v.matched() == 1)
            time.sleep(0.2)
            assert v.take() == []


def test_a_topic_keeps_one_type_per_participant():
    with Participant(DOMAIN, namespace=NAMESPACE) as p:
        p.writer("typed_once", String, SYSTEM_DEFAULT)
        try:
            p.reader("typed_once", JointState, SYSTEM_DEFAULT)
        except Exception as err:  # noqa: BLE001 - the message is what is checked
            assert "already a std_msgs/msg/String topic" in str(err)
        else:
            raise AssertionError("a second type on one topic was accepted")


def test_a_configuration_given_overrides_cyclonedds_uri_and_is_shared_within_a_process():
    """`--ros2-loopback` hands the shipped config to the participant itself: with CYCLONEDDS_URI naming an
    interface that does not exist (so a participant on it cannot be made), the given config still works, and two
    participants of one process share it."""
    script = (
        "from app.ros2.participant import Participant, Ros2Error, loopback_uri\n"
        f"d = {DOMAIN}\n"
        "try:\n"
        "    Participant(d)\n"
        "    print('env config used')\n"
        "except Ros2Error:\n"
        "    print('env config refused')\n"
        "a = Participant(d, config=loopback_uri())\n"
        "b = Participant(d, config=loopback_uri())\n"
        "try:\n"
        "    Participant(d, config='<CycloneDDS/>')\n"
        "except Ros2Error as err:\n"
        "    print('other config:', err)\n"
        "a.close(); b.close()\n"
        "print('shared: ok')\n")
    bad = ('<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="nonexistent0"/></Interfaces>'
           '</General></Domain></CycloneDDS>')
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "CYCLONEDDS_URI": bad})
    lines = out.stdout.splitlines()
    assert lines[0] == "env config refused"
    assert lines[1] == f"other config: DDS domain {DOMAIN} already runs with another configuration in this process"
    assert lines[2] == "shared: ok"
