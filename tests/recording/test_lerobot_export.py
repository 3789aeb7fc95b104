"""`embody export lerobot` and `POST /api/recordings/{id}/export`: the LeRobot v3.0 layout, values equal to the
recording's, and bad input refused with nothing written."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest

from app.operator.angles import ANGLE_NAMES
from app.recording.lerobot_export import ExportError, export_lerobot, feature_stats
from app.recording.store import repair
from tests.recording.lerobot_data import expected_frames, make_recording
from tests.recording.test_recordings import run, stream

VECTORS = ("observation.state", "action", "observation.operator", "observation.tool")


def read_dataset(root: Path) -> tuple[dict, dict, dict, dict, dict]:
    info = json.loads((root / "meta" / "info.json").read_text())
    stats = json.loads((root / "meta" / "stats.json").read_text())
    data = pq.read_table(root / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    tasks = pq.read_table(root / "meta" / "tasks.parquet").to_pydict()
    return info, stats, data, episodes, tasks


def test_two_recordings_become_two_episodes_with_the_recorded_values(tmp_path, gen3):
    a, data_a = make_recording(tmp_path, "alpha", n=400, seed=1)
    b, data_b = make_recording(tmp_path, "beta", kind="demonstration", n=300, rate_hz=100.0, measured=True,
                               frame_lag_ns=3_000_000, extra_meta={"action": "wave"}, seed=2)
    out = tmp_path / "dataset"
    summary = export_lerobot([a, b], out, fps=30)
    info, stats, data, episodes, tasks = read_dataset(out)

    exp = [expected_frames(data_a, 30), expected_frames(data_b, 30)]
    lengths = [len(e["action"]) for e in exp]
    assert 58 <= lengths[0] <= 60 and 88 <= lengths[1] <= 90  # about 2 s and 3 s at 30 fps
    assert summary["frames"] == info["total_frames"] == sum(lengths) == len(data["index"])
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["robot_type"] == "gen3"
    assert info["total_episodes"] == 2 and info["total_tasks"] == 2
    assert info["embody"]["bundle_ids"] == ["bundle-alpha", "bundle-beta"]
    feats = info["features"]
    assert feats["observation.state"]["names"] == feats["action"]["names"] == list(gen3.joint_names)
    assert feats["observation.operator"]["names"] == list(ANGLE_NAMES) and feats["observation.operator"]["shape"] == [12]
    assert feats["observation.tool"]["names"] == ["x", "y", "z", "qw", "qx", "qy", "qz"]
    assert set(feats) == set(data)

    assert data["index"] == list(range(sum(lengths)))
    assert data["episode_index"] == [0] * lengths[0] + [1] * lengths[1]
    assert data["frame_index"] == list(range(lengths[0])) + list(range(lengths[1]))
    assert data["task_index"] == [0] * lengths[0] + [1] * lengths[1]
    assert tasks["__index_level_0__"] == ["teleoperation", "demonstration: wave"] and tasks["task_index"] == [0, 1]
    for e, (lo, hi) in enumerate([(0, lengths[0]), (lengths[0], sum(lengths))]):
        np.testing.assert_allclose(data["timestamp"][lo:hi], exp[e]["timestamp"], atol=1e-6)
        for key in VECTORS:
            np.testing.assert_allclose(np.array(data[key][lo:hi]), exp[e][key], rtol=1e-6, atol=1e-6)
        assert episodes["dataset_from_index"][e] == lo and episodes["dataset_to_index"][e] == hi
        assert episodes["length"][e] == hi - lo
    # the measured joints where the recording has them, the sent ones as the action
    lo = lengths[0]
    assert not np.allclose(np.array(data["observation.state"][lo:]), np.array(data["action"][lo:]))
    np.testing.assert_allclose(np.array(data["action"][lo:]) - np.array(data["observation.state"][lo:]), 0.001,
                               atol=1e-6)
    assert episodes["embody/recording"] == [a.stem, b.stem]
    # stats over the whole dataset, per feature and column
    for key in VECTORS:
        values = np.array(data[key], dtype=np.float64)
        s = stats[key]
        np.testing.assert_allclose(s["mean"], values.mean(axis=0), rtol=1e-9)
        np.testing.assert_allclose(s["std"], values.std(axis=0), rtol=1e-9)
        np.testing.assert_allclose(s["min"], values.min(axis=0))
        np.testing.assert_allclose(s["q50"], np.median(values, axis=0), rtol=1e-9)
        assert s["count"] == [sum(lengths)]
        np.testing.assert_allclose(episodes[f"stats/{key}/mean"][1], values[lo:].mean(axis=0), rtol=1e-9)
    assert stats["index"]["max"] == [sum(lengths) - 1]


def test_feature_stats_have_lerobots_keys():
    s = feature_stats(np.arange(10.0).reshape(5, 2))
    assert set(s) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    assert s["min"] == [0.0, 1.0] and s["max"] == [8.0, 9.0] and s["count"] == [5]


def _no_leftovers(parent: Path, out: Path) -> None:
    assert not out.exists()
    assert not [p for p in parent.iterdir() if p.name.endswith(".part")]


def test_bad_recordings_are_refused_and_nothing_is_written(tmp_path):
    good, data = make_recording(tmp_path, "good", n=200, crash_after=100)
    out = tmp_path / "out" / "dataset"
    out.parent.mkdir()

    empty, _ = make_recording(tmp_path, "empty", n=0)
    with pytest.raises(ExportError, match="empty: 0 robot targets and 0 operator frames"):
        export_lerobot([good, empty], out)
    _no_leftovers(out.parent, out)

    panda, _ = make_recording(tmp_path, "panda", robot="panda", n=50)
    with pytest.raises(ExportError, match="robot 'panda', the dataset is of 'gen3'"):
        export_lerobot([good, panda], out)
    with pytest.raises(ExportError, match="robot 'gen3', the dataset is of 'panda'"):
        export_lerobot([good], out, robot="panda")
    _no_leftovers(out.parent, out)

    calib, _ = make_recording(tmp_path, "calib", kind="calibration", n=50)
    with pytest.raises(ExportError, match="'calibration' recording"):
        export_lerobot([calib], out)

    # cut by a crash: the file ends mid-record, without summary and footer
    crashed = tmp_path / "crashed-20260101T000000Z.mcap"
    crashed.write_bytes(data["crashed"] + b"\x05\x40\x00")  # and a record begun, not finished
    with pytest.raises(ExportError, match="incomplete"):
        export_lerobot([crashed], out)
    _no_leftovers(out.parent, out)
    assert repair(crashed)  # what the server does on its next start
    with pytest.raises(ExportError, match="cut short by a crash"):
        export_lerobot([crashed], out)
    partial = export_lerobot([crashed], out, allow_partial=True)
    assert partial["per_episode"][0]["partial"] is True and 10 <= partial["frames"] <= 15
    shutil.rmtree(out)

    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"hello")
    with pytest.raises(ExportError, match="not an MCAP"):
        export_lerobot([not_mcap], out)

    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not an empty folder"):
        export_lerobot([good], out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    (out / "keep.txt").unlink()
    assert export_lerobot([good], out)["frames"] > 0  # an empty folder is fine


def test_cli_writes_the_dataset_and_a_mistake_is_one_line(tmp_path):
    rec, data = make_recording(tmp_path, "clirec", n=200)
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "app.cli", "export", "lerobot"]
    ok = subprocess.run([*cmd, rec.stem, "--recordings-dir", str(tmp_path), "--out", str(out), "--fps", "50",
                         "--task", "wave at the robot"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert "1 episodes" in ok.stdout
    info, _, dataset, _, tasks = read_dataset(out)
    assert info["fps"] == 50 and len(dataset["index"]) == len(expected_frames(data, 50)["action"])
    assert tasks["__index_level_0__"] == ["wave at the robot"]
    for args in ([rec.stem, "--recordings-dir", str(tmp_path), "--out", str(out)],  # out exists
                 ["nosuch", "--recordings-dir", str(tmp_path), "--out", str(tmp_path / "other")]):
        bad = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2
        assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
        assert bad.stderr.startswith("embody export lerobot: ")
    assert not (tmp_path / "other").exists()


def test_export_route_answers_the_dataset_as_an_archive(rec_server):
    live = rec_server
    with httpx.Client(base_url=live.http_url, timeout=60) as http:
        rec = http.post("/api/recordings", json={"name": "toexport"}).json()
        r = http.post(f"/api/recordings/{rec['id']}/export")
        assert r.status_code == 409 and "in progress" in r.json()["detail"]
        run(stream(live.operator_url, 150, service=live.service))
        info = http.post(f"/api/recordings/{rec['id']}/stop").json()
        r = http.post(f"/api/recordings/{rec['id']}/export", json={"fps": 20})
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/zip"
        assert f'{rec["id"]}-lerobot.zip' in r.headers["content-disposition"]
        assert http.post("/api/recordings/nosuch/export").status_code == 404
        empty = http.post("/api/recordings", json={"name": "nothing"}).json()
        http.post(f"/api/recordings/{empty['id']}/stop")
        r_empty = http.post(f"/api/recordings/{empty['id']}/export")
        assert r_empty.status_code == 400 and "empty" in r_empty.json()["detail"]
        r_tgz = http.post(f"/api/recordings/{rec['id']}/export", json={"archive": "tar.gz"})
        assert r_tgz.status_code == 200 and r_tgz.content[:2] == b"\x1f\x8b"
    zf = zipfile.ZipFile(io.BytesIO(r.content))
    top = f"{rec['id']}-lerobot"
    assert {f"{top}/meta/info.json", f"{top}/meta/stats.json", f"{top}/meta/tasks.parquet",
            f"{top}/meta/episodes/chunk-000/file-000.parquet", f"{top}/data/chunk-000/file-000.parquet"} <= set(
        zf.namelist())
    meta = json.loads(zf.read(f"{top}/meta/info.json"))
    assert meta["fps"] == 20 and meta["total_episodes"] == 1 and meta["robot_type"] == "gen3"
    assert meta["embody"]["bundle_ids"] == [live.service.active.id]
    # 150 frames at 100 Hz: about 1.5 s, so about 30 frames at 20 fps
    assert 25 <= meta["total_frames"] <= 32
    assert info["messages"]["/robot/target"] == 150
