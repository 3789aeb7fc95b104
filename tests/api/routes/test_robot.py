"""`/api/robot/*` (app/api/routes/robot.py): state, e-stop, reset."""

from __future__ import annotations

import numpy as np


def test_robot_state_has_joints_and_tool_pose(client):
    body = client.get("/api/robot/state").json()
    assert len(body["q"]) == 7 and len(body["tool"]["xyz"]) == 3 and len(body["tool"]["quat_wxyz"]) == 4
    assert body["joint_names"][0] == "joint_1"
    assert abs(np.linalg.norm(body["tool"]["quat_wxyz"]) - 1) < 1e-6


def test_estop_latches_until_reset(client):
    assert client.post("/api/robot/estop").json() == {"estopped": True}
    assert client.get("/api/robot/state").json()["estopped"] is True
    assert client.get("/api/health").json()["estopped"] is True
    assert client.post("/api/robot/reset").json() == {"estopped": False}
    assert client.get("/api/robot/state").json()["estopped"] is False
