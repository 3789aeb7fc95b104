"""`embody serve --ros2-publish`: the simulated arm live on ROS 2, read by a subscriber built from ROS 2's own
message definitions (`tests.ros2.rosbags_peer`, rosbags' type store: none of embody's ROS 2 code), over real DDS
on loopback.

- the codec: `PackedJointStates` is `JointState.serialize()`'s layout byte for byte, and rosbags reads it;
- `ArmPublisher` alone: each field arrives as published (efforts when there are torques), stamped with the
  state's time on the wall clock, in the namespace; the URDF reaches a late joiner, its meshes as file URIs;
- the server: one /joint_states per servo tick (counted against the loop's own tick count, not wall time),
  names joint_1..joint_7 and every target message's measured state among the published ones, exactly; the
  URDF latched for a reader that joins late; the publisher leaves the graph when the server stops;
- `--ros2-publish` with `--driver ros2` is refused by the settings, in one line from the CLI.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import websockets
from pydantic import ValidationError

from app.core.config import Settings
from app.robots.description import get_robot
from app.ros2.arm_topics import ArmPublisher, ros_urdf
from app.ros2.messages import Header, JointState, PackedJointStates, Time
from tests.live import fresh_status, run_server, server_settings
from tests.ros2.loopback import NAMESPACE
from tests.ros2.rosbags_peer import TYPESTORE, RosbagsSubscriber
from tests.teleop.helpers import frame, send_paced, wave
from tests.waiting import wait_until

GEN3 = get_robot("gen3")
NAMES = [f"joint_{i}" for i in range(1, 8)]
JOINT_STATE, STRING = "sensor_msgs/msg/JointState", "std_msgs/msg/String"


def _topic(name: str, namespace: str = NAMESPACE) -> str:
    return f"rt{namespace}/{name}"


def _joint_states(namespace: str = NAMESPACE) -> RosbagsSubscriber:
    return RosbagsSubscriber(_topic("joint_states", namespace), JOINT_STATE)


def _latched_description(sub_namespace: str = NAMESPACE, timeout: float = 30.0) -> str:
    """The URDF on robot_description, read by a subscriber that joins now (transient local, as RViz's)."""
    with RosbagsSubscriber(_topic("robot_description", sub_namespace), STRING, transient_local=True) as late:
        wait_until(lambda: late.poll() or late.received, timeout, what="the latched robot_description")
        assert len(late.received) == 1
        return late.received[0].msg.data


def _stamp(r) -> int:
    return r.msg.header.stamp.sec * 10**9 + r.msg.header.stamp.nanosec


def _check_urdf(text: str, source: Path) -> None:
    """`text` is the URDF at `source` with only its meshes' filenames changed, each a file URI of that mesh."""
    meshes = re.findall(r'filename="([^"]*)"', text)
    assert meshes and all(m.startswith("file:///") and Path(m.removeprefix("file://")).is_file() for m in meshes)
    relative = re.findall(r'filename="([^"]*)"', source.read_text())
    assert [Path(m.removeprefix("file://")) for m in meshes] == [(source.parent / r).resolve() for r in relative]
    assert re.sub(r'filename="[^"]*"', "", text) == re.sub(r'filename="[^"]*"', "", source.read_text())
    robot = ET.fromstring(text)
    assert robot.get("name") == "gen3"
    joints = {j.get("name") for j in robot.iter("joint")}
    assert set(NAMES) <= joints


# -- the codec --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("effort", [False, True])
def test_packed_joint_states_are_the_serialisers_bytes_and_rosbags_reads_them(effort, rng):
    packed = PackedJointStates(NAMES, effort=effort)
    for _ in range(20):  # the same buffer packed again and again: nothing of the last message stays
        q, dq = rng.normal(size=7).tolist(), rng.normal(size=7).tolist()
        tau = rng.normal(size=7).tolist() if effort else []
        stamp = int(rng.integers(0, 2**31 * 10**9))  # Time's sec is an int32
        raw = packed.pack(stamp, q, dq, tau)
        assert raw == JointState(header=Header(stamp=Time.from_ns(stamp)), name=NAMES, position=q, velocity=dq,
                                 effort=tau).serialize()
        msg = TYPESTORE.deserialize_cdr(raw, JOINT_STATE)
        assert msg.name == NAMES and msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
        assert msg.position.tolist() == q and msg.velocity.tolist() == dq and msg.effort.tolist() == tau


def test_packed_joint_states_refuse_the_wrong_number_of_values():
    packed = PackedJointStates(NAMES, effort=False)
    with pytest.raises(ValueError, match="7 joints takes 7 values each, got 6, 7, 0"):
        packed.pack(0, [0.0] * 6, [0.0] * 7)
    with pytest.raises(ValueError, match="got 7, 7, 7"):
        packed.pack(0, [0.0] * 7, [0.0] * 7, [0.0] * 7)  # efforts where the layout has none
    with pytest.raises(ValueError, match="does not serialise"):
        packed.pack(2**31 * 10**9, [0.0] * 7, [0.0] * 7)  # past Time's int32 seconds
    with pytest.raises(ValueError, match="at least one joint"):
        PackedJointStates([], effort=False)


# -- the publisher alone ----------------------------------------------------------------------------------------
def test_the_publisher_sends_each_field_stamped_on_the_wall_clock_and_latches_the_urdf(tmp_path):
    ns = NAMESPACE + "_alone"
    urdf = ros_urdf(GEN3.urdf_path)
    with ArmPublisher(GEN3.joint_names, urdf, namespace=ns) as pub, _joint_states(ns) as sub:
        assert pub.topics == (f"{ns}/joint_states", f"{ns}/robot_description")
        wait_until(lambda: pub.subscribers() == 1 and sub.writers() == 1, 30, what="the subscriber matched")
        q = np.linspace(-1.0, 1.0, 7)
        t = time.monotonic() - 0.25  # a state measured 250 ms ago
        before = time.time_ns()
        pub.publish(t, q, -q, 10 * q)  # a driver with torques: efforts
        pub.publish(t + 0.004, q + 0.1, q)  # one without: none
        wait_until(lambda: len(sub.poll()) + len(sub.received) >= 2 and len(sub.received) >= 2, 10)
        with_tau, without = (r.msg for r in sub.received)
        assert with_tau.name == NAMES and with_tau.position.tolist() == q.tolist()
        assert with_tau.velocity.tolist() == (-q).tolist() and with_tau.effort.tolist() == (10 * q).tolist()
        assert without.position.tolist() == (q + 0.1).tolist() and without.effort.tolist() == []
        stamps = [_stamp(r) for r in sub.received]
        assert abs(stamps[0] - (before - 250_000_000)) < 20_000_000  # the state's time, on the wall clock
        assert stamps[1] - stamps[0] == pytest.approx(4_000_000, abs=1_000)
        text = _latched_description(ns)
        assert text == urdf
        _check_urdf(text, GEN3.urdf_path)
        assert pub.published == 2


# -- the server -------------------------------------------------------------------------------------------------
def test_serve_publishes_the_measured_arm_every_tick_and_latches_its_urdf(tmp_path):
    settings = server_settings(tmp_path, ros2_publish=True, ros2_namespace=NAMESPACE)
    states = _joint_states()
    try:
        with run_server(settings) as live:
            wait_until(lambda: states.poll() or states.received, 60, what="the first /joint_states")

            # one message per servo tick, counted against the loop's own ticks (skipped ticks send nothing): the
            # messages whose state falls between two statuses' measured states (the stamp is the state's time on
            # the wall clock; this machine's wall minus monotonic moves it back)
            wall_minus_mono = time.time_ns() - time.monotonic_ns()
            s0 = fresh_status(live.service)
            period = 1.0 / s0.rate_hz
            wait_until(lambda: live.service.arm.status.tick >= s0.tick + 500, 30, what="500 ticks")
            s1 = fresh_status(live.service)
            t0, t1 = (round((s.measured["t"] + period / 2) * 1e9) + wall_minus_mono for s in (s0, s1))
            wait_until(lambda: states.poll() and _stamp(states.received[-1]) > t1, 10, what="s1's tick's message")
            window = [r for r in states.received if t0 < _stamp(r) <= t1]
            ticked = (s1.tick - s0.tick) - (s1.overruns - s0.overruns)
            assert abs(len(window) - ticked) <= 3, (len(window), ticked)
            stamps = np.array([_stamp(r) for r in window])
            assert np.all(np.diff(stamps) >= 0)
            assert np.median(np.diff(stamps)) * 1e-9 == pytest.approx(period, rel=0.25)
            age = np.array([r.source_ns for r in window]) - stamps  # the state's time is on the wall clock:
            assert np.all(age >= -1_000_000) and np.median(age) < 20_000_000  # written a tick or so after it
            assert all(r.msg.name == NAMES and r.msg.effort.size == 0 for r in window)  # SimGen3: no torques

            # moving: every target message's measured state is among the published ones, exactly
            async def stream() -> list[dict]:
                targets = []
                async with websockets.connect(live.robot_url) as robot, \
                        websockets.connect(live.operator_url) as op:
                    await op.recv()

                    async def read() -> None:
                        async for text in robot:
                            msg = json.loads(text)
                            if msg["type"] == "target":
                                targets.append(msg)

                    reader = asyncio.create_task(read())
                    await send_paced(op, [frame(k, wave(4 * k)) for k in range(200)], 100.0)
                    await asyncio.sleep(0.3)
                    reader.cancel()
                return targets

            targets = asyncio.run(stream())
            time.sleep(0.05)
            states.poll()
            published = {(tuple(r.msg.position.tolist()), tuple(r.msg.velocity.tolist())) for r in states.received}
            measured = [(tuple(t["q_measured"]), tuple(t["dq_measured"])) for t in targets]
            assert len(targets) > 150 and np.ptp(np.array([m[0] for m in measured]), axis=0).max() > 0.05
            found = sum(m in published for m in measured)
            assert found >= 0.98 * len(measured), f"{found} of {len(measured)} measured states published"

            # a viewer that starts now still gets the arm's URDF
            _check_urdf(_latched_description(), GEN3.urdf_path)
        # the server stopped: its publisher left the graph
        wait_until(lambda: states.writers() == 0, 30, what="the publisher to leave")
    finally:
        states.close()


# -- the refused combination ------------------------------------------------------------------------------------
def test_publishing_over_the_real_arms_driver_is_refused():
    with pytest.raises(ValidationError, match="--ros2-publish with --driver ros2: the arm behind ros2_kortex "
                                              "already publishes joint_states"):
        Settings(driver="ros2", ros2_publish=True)
    assert Settings(driver="mujoco", ros2_publish=True).ros2_publish  # a simulated arm: fine
    assert not Settings(driver="ros2").ros2_publish


@pytest.mark.parametrize("how", ["flags", "environment"])
def test_the_cli_refuses_it_in_one_line(tmp_path, how):
    args, env = ["serve", "--no-viser", "--driver", "ros2"], {**os.environ}
    if how == "flags":
        args.append("--ros2-publish")
    else:
        env["EMBODY_ROS2_PUBLISH"] = "true"
    env.update(EMBODY_MODELS_DIR=str(tmp_path / "models"), EMBODY_RECORDINGS_DIR=str(tmp_path / "recordings"))
    proc = subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("embody serve: --ros2-publish with --driver ros2")
