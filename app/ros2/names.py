"""ROS 2 names: a topic's fully qualified name from a name and a namespace, and the DDS topic that carries it.

ROS 2's rules ("Topic and Service name mapping to DDS", design.ros2.org): a name is tokens of letters, digits
and underscores separated by single slashes; no token starts with a digit, no name holds `__` or ends in `/`.
A name starting with `/` is absolute and ignores the namespace; any other is relative and is resolved inside
the namespace (`joint_states` in `/arm1` is `/arm1/joint_states`), as a ROS node resolves it. Private names
(`~/...`) and substitutions (`{node}`) need a node of one's own and are refused. On the wire a topic is named
`rt` + its fully qualified name: `/joint_states` travels as `rt/joint_states`.
"""

from __future__ import annotations

import re
from typing import Final

from app.core.errors import EmbodyError

#: The prefix rmw layers put before a topic's fully qualified name ("ROS topic").
TOPIC_PREFIX: Final = "rt"

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class Ros2NameError(EmbodyError, ValueError):
    """A topic name or namespace that breaks ROS 2's naming rules (the message says which rule)."""


def _check(name: str, what: str) -> None:
    if "__" in name:
        raise Ros2NameError(f"{what} {name!r}: ROS 2 names may not contain '__'")
    body = name[1:] if name.startswith("/") else name
    if not body:
        return
    if body.endswith("/"):
        raise Ros2NameError(f"{what} {name!r}: ROS 2 names may not end with '/'")
    for token in body.split("/"):
        if not token:
            raise Ros2NameError(f"{what} {name!r}: ROS 2 names may not contain '//'")
        if not _TOKEN.fullmatch(token):
            raise Ros2NameError(f"{what} {name!r}: each part is letters, digits and '_' and starts with a letter "
                                f"or '_' (not {token!r})")


def namespace(ns: str) -> str:
    """`ns` as an absolute namespace: '' and '/' are the root '/', 'arm1' is '/arm1'."""
    ns = ns.strip()
    if ns in ("", "/"):
        return "/"
    full = ns if ns.startswith("/") else "/" + ns
    _check(full, "namespace")
    return full


def fully_qualified(name: str, ns: str = "/") -> str:
    """The topic's fully qualified name: `name` if it is absolute, else `name` inside the namespace `ns`."""
    if not name or name == "/":
        raise Ros2NameError(f"topic name {name!r}: a topic needs a name")
    if name.startswith("~") or "{" in name or "}" in name:
        raise Ros2NameError(f"topic name {name!r}: private names and substitutions need a node; give the full "
                            "name (e.g. /joint_trajectory_controller/joint_trajectory)")
    _check(name, "topic name")
    if name.startswith("/"):
        return name
    base = namespace(ns)
    return ("" if base == "/" else base) + "/" + name


def dds_topic(name: str, ns: str = "/") -> str:
    """The DDS topic that carries ROS 2 topic `name` (in namespace `ns`): `rt/joint_states`."""
    return TOPIC_PREFIX + fully_qualified(name, ns)
