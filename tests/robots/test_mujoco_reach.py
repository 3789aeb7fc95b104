"""`embody experiment reach --driver mujoco`: the reach experiment on the physics arm, scored on the measured tool."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from app.console.targets import TARGETS
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics


@pytest.mark.slow
def test_a_participant_reaches_toward_the_targets_on_the_physics_arm():
    from app.experiment.reach import report, run_experiment

    logs = run_experiment("vae", [1], trials=1, timeout_s=10.0, settle_s=3.0, seed=0, driver="mujoco")
    contacts = logs[0].contacts
    assert [c.target for c in contacts] == [t.name for t in TARGETS]
    start_tool = Kinematics(get_robot("gen3")).tool_pose(np.array(get_robot("gen3").start)).translation
    for c, target in zip(contacts, TARGETS, strict=True):
        start_cm = 100 * float(np.linalg.norm(start_tool - target.centre))
        assert c.distance_cm < 0.5 * start_cm, (c, start_cm)  # the measured arm was brought to the target
    text = report({"vae": logs}, {"participants": "1", "trials": 1, "driver": "mujoco"})
    assert "--driver mujoco" in text


def test_reach_with_an_unknown_driver_says_so_in_one_line():
    proc = subprocess.run([sys.executable, "-m", "app.cli", "experiment", "reach", "--driver", "bullet"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["embody experiment reach: unknown driver 'bullet'; kinds: sim, mujoco, ros2"]
