"""An exported dataset read back through the LeRobot project's own reader (`LeRobotDataset` of the standalone
`lerobot-dataset` package, the `[lerobot]` extra): frame counts, features, timestamps and values.

The package pins numpy < 2.3 (through OpenCV), so it lives in its own environment (`.ci/run` makes one and runs
this module there with EMBODY_REQUIRE_LEROBOT=1, where a missing reader fails instead of skipping). Its reader
imports torchvision for image transforms at import time, and PyPI's torchvision wheels need a CUDA build of
torch; a dataset without images or videos never calls it, so when torchvision cannot be imported the test
stands in empty modules for it (nothing of the reader's own code is replaced).
"""

from __future__ import annotations

import importlib
import importlib.machinery
import os
import sys
import types

import numpy as np
import pytest

from app.operator.angles import ANGLE_NAMES
from app.recording.lerobot_export import export_lerobot
from tests.recording.lerobot_data import expected_frames, make_recording


def _empty_module(name: str) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=True)
    module.__path__ = []  # a package, so its submodules import

    def attribute(attr: str) -> type:  # any public name it is asked for: an empty class
        if attr.startswith("__"):
            raise AttributeError(attr)
        return type(attr, (), {})

    module.__getattr__ = attribute
    return module


def _reader():
    try:
        importlib.import_module("torchvision")
    except Exception:  # noqa: BLE001 - absent, or a CUDA-only build beside a CPU torch
        for key in [k for k in sys.modules if k == "torchvision" or k.startswith("torchvision.")]:
            del sys.modules[key]
        for name in ("torchvision", "torchvision.transforms", "torchvision.transforms.v2",
                     "torchvision.transforms.v2.functional", "torchvision.io"):
            sys.modules[name] = _empty_module(name)
    if os.environ.get("EMBODY_REQUIRE_LEROBOT") == "1":
        module = importlib.import_module("ledataset.datasets.lerobot_dataset")
    else:
        module = pytest.importorskip("ledataset.datasets.lerobot_dataset",
                                     reason="lerobot-dataset is not installed (pip install -e '.[lerobot]')")
    return module.LeRobotDataset


def test_lerobot_dataset_reads_the_export_back(tmp_path, gen3):
    LeRobotDataset = _reader()
    a, data_a = make_recording(tmp_path, "first", n=300, seed=3)
    b, data_b = make_recording(tmp_path, "second", kind="demonstration", n=250, rate_hz=100.0, measured=True,
                               extra_meta={"action": "reach"}, seed=4)
    root = tmp_path / "dataset"
    export_lerobot([a, b], root, fps=25)
    ds = LeRobotDataset("embody/export-test", root=root)
    exp = [expected_frames(data_a, 25), expected_frames(data_b, 25)]
    lengths = [len(e["action"]) for e in exp]

    assert ds.num_episodes == 2 and ds.num_frames == len(ds) == sum(lengths)
    assert ds.fps == 25 and ds.meta.robot_type == "gen3"
    assert ds.meta.total_tasks == 2
    assert ds.meta.features["observation.state"]["names"] == list(gen3.joint_names)
    assert ds.meta.features["observation.operator"]["names"] == list(ANGLE_NAMES)
    assert tuple(ds.meta.features["observation.tool"]["shape"]) == (7,)
    for key in ("mean", "std", "min", "max"):
        assert ds.meta.stats["action"][key].shape == (7,)

    k = 0
    for e, n in enumerate(lengths):
        for f in range(n):
            item = ds[k]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == f and int(item["index"]) == k
            assert float(item["timestamp"]) == pytest.approx(f / 25, abs=1e-5)
            for key in ("observation.state", "action", "observation.operator", "observation.tool"):
                np.testing.assert_allclose(item[key].numpy(), exp[e][key][f], rtol=1e-6, atol=1e-6)
            k += 1
    assert ds[0]["task"] == "teleoperation" and ds[sum(lengths) - 1]["task"] == "demonstration: reach"
