"""DDS for the tests: the loopback interface only, a domain and a namespace of this test session's own.

Importing this module points Cyclone DDS at the shipped loopback configuration (`CYCLONEDDS_URI`: 127.0.0.1
only, no multicast) and sets `ROS_DOMAIN_ID` to a domain drawn from the process id, before any participant
exists. Child processes (the stand-in robot, the raw peers) inherit both, and `EMBODY_TEST_DDS` carries the
session's domain and namespace to them, so that a child importing this module keeps its parent's. `NAMESPACE`
keeps two sessions that draw the same domain apart. Every test module that makes a participant imports it.
"""

from __future__ import annotations

import os

from app.ros2.participant import MAX_DOMAIN_ID, loopback_uri

_SESSION = "EMBODY_TEST_DDS"
if _SESSION not in os.environ:  # the session's first process: draw them (1-232; 0 is ROS 2's default domain)
    os.environ[_SESSION] = f"{1 + os.getpid() % MAX_DOMAIN_ID} /embody_test_{os.getpid()}"
_domain, NAMESPACE = os.environ[_SESSION].split()
DOMAIN = int(_domain)

os.environ["CYCLONEDDS_URI"] = loopback_uri()
os.environ["ROS_DOMAIN_ID"] = str(DOMAIN)
