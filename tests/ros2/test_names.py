"""ROS 2's naming on the wire: fully qualified topic names and their DDS topics (design.ros2.org, "Topic and
Service name mapping to DDS"), and the domain from ROS_DOMAIN_ID."""

from __future__ import annotations

import pytest

from app.ros2.names import Ros2NameError, dds_topic, fully_qualified, namespace
from app.ros2.participant import Ros2Error, domain_id


@pytest.mark.parametrize(("name", "ns", "wire"), [
    ("/joint_states", "/", "rt/joint_states"),  # the design article's examples: /foo -> rt/foo
    ("joint_states", "/", "rt/joint_states"),
    ("joint_states", "", "rt/joint_states"),
    ("joint_states", "/arm1", "rt/arm1/joint_states"),  # relative: inside the namespace
    ("joint_states", "arm1", "rt/arm1/joint_states"),
    ("/joint_states", "/arm1", "rt/joint_states"),  # absolute: the namespace does not apply
    ("joint_trajectory_controller/joint_trajectory", "/", "rt/joint_trajectory_controller/joint_trajectory"),
    ("joint_trajectory_controller/joint_trajectory", "/left/arm",
     "rt/left/arm/joint_trajectory_controller/joint_trajectory"),
    ("_private_ish/x9", "/", "rt/_private_ish/x9"),
])
def test_topic_names_resolve_as_a_ros2_node_resolves_them(name, ns, wire):
    assert dds_topic(name, ns) == wire
    assert fully_qualified(name, ns) == wire.removeprefix("rt")


@pytest.mark.parametrize(("name", "rule"), [
    ("", "needs a name"),
    ("/", "needs a name"),
    ("joint__states", "'__'"),
    ("joint_states/", "end with '/'"),
    ("a//b", "'//'"),
    ("9lives", "starts with a letter"),
    ("arm/2nd", "starts with a letter"),
    ("joint-states", "letters, digits and '_'"),
    ("~/joint_trajectory", "private names"),
    ("{node}/x", "substitutions"),
])
def test_names_that_break_ros2_rules_are_refused_with_the_rule(name, rule):
    with pytest.raises(Ros2NameError, match=rule):
        fully_qualified(name, "/")


def test_a_namespace_is_absolute_and_checked():
    assert namespace("") == "/" and namespace("/") == "/" and namespace("arm1") == "/arm1"
    with pytest.raises(Ros2NameError, match="'__'"):
        namespace("/arm__1")


def test_the_domain_comes_from_the_setting_else_ros_domain_id_else_zero():
    assert domain_id(None, {}) == 0
    assert domain_id(None, {"ROS_DOMAIN_ID": ""}) == 0
    assert domain_id(None, {"ROS_DOMAIN_ID": " 42 "}) == 42
    assert domain_id(7, {"ROS_DOMAIN_ID": "42"}) == 7
    with pytest.raises(Ros2Error, match="not a whole number"):
        domain_id(None, {"ROS_DOMAIN_ID": "forty"})
    with pytest.raises(Ros2Error, match="outside 0-232"):
        domain_id(233, {})
