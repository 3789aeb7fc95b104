"""`embody evaluate` on a fresh clone: a missing or bad input is one clear line and a non-zero exit, or the missing
robot dataset is built with one line saying so; never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.core.errors import DatasetError
from app.core.paths import ROOT, models_dir
from app.learning import robot_dataset
from app.learning.evaluation.cli import robot_dataset_for_cli


def run_cli(tmp_path: Path, *args: str, data: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "EMBODY_DATA_DIR": str(data or tmp_path / "data")}
    return subprocess.run([sys.executable, "-m", "app.cli", "evaluate", "--out", str(tmp_path / "out"), *args],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


def assert_one_line(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("embody evaluate: "), proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    for fragment in fragments:
        assert fragment in lines[0]


def test_a_missing_robot_dataset_names_the_command_that_builds_it(tmp_path):
    proc = run_cli(tmp_path, "--no-build")
    assert_one_line(proc, "robot_trajectories.safetensors is missing", "`embody dataset robot`")
    assert not (tmp_path / "out" / "report.md").exists()


def test_a_missing_bundle_is_one_line(tmp_path):
    proc = run_cli(tmp_path, "--bundle", str(tmp_path / "nope.safetensors"))
    assert_one_line(proc, "nope.safetensors: no such bundle file")
    proc = run_cli(tmp_path, "--bundles", str(models_dir() / "default.safetensors"), str(tmp_path / "gone.st"))
    assert_one_line(proc, "gone.st: no such bundle file")


def test_a_corrupt_robot_dataset_says_how_to_rebuild_it(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / robot_dataset.DEFAULT_FILENAME).write_bytes(b"not a dataset")
    proc = run_cli(tmp_path, data=data)
    assert_one_line(proc, "rebuild it with `embody dataset robot`")


def test_a_missing_robot_dataset_is_built_with_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path))
    real = robot_dataset.generate_robot_dataset
    monkeypatch.setattr(robot_dataset, "generate_robot_dataset",
                        lambda **kw: real(**{**kw, "n": 12, "workers": 1}))
    with pytest.raises(DatasetError, match="embody dataset robot"):
        robot_dataset_for_cli(build=False)
    ds = robot_dataset_for_cli(build=True)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"the robot dataset {tmp_path / robot_dataset.DEFAULT_FILENAME} is missing: building it now "
                   "(embody dataset robot)"]
    assert (tmp_path / robot_dataset.DEFAULT_FILENAME).is_file() and len(ds.windows) > 0
    again = robot_dataset_for_cli(build=False)  # now present: loaded, nothing printed
    assert again.content_hash == ds.content_hash and capsys.readouterr().err == ""
