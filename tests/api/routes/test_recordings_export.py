"""`POST /api/recordings/{id}/export` with `{"format": "ros2bag"}` against a real server: the bag answered as an
archive, read back with rosbags against the recording as the `mcap` package reads it; the LeRobot default and its
requests unchanged; a request mixing the formats' options, a recording in progress, cut by a crash or of another
robot refused; the request model in the OpenAPI document."""

from __future__ import annotations

import io
import json
import tarfile
import zipfile
from pathlib import Path

import httpx
import numpy as np
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from app.recording.store import repair
from tests.recording.lerobot_data import make_recording
from tests.recording.test_recordings import run, stream
from tests.teleop.helpers import covered

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def recorded(path: Path, topic: str) -> list[tuple[int, dict]]:
    """(log time, message) of one channel of a recording, read with the mcap package."""
    with open(path, "rb") as fh:
        return [(m.log_time, json.loads(m.data)) for _, c, m in make_reader(fh).iter_messages(topics=[topic])]


def bag_from_zip(data: bytes, top: str, into: Path) -> Path:
    zf = zipfile.ZipFile(io.BytesIO(data))
    names = zf.namelist()
    assert {n.split("/")[0] for n in names} == {top}
    assert f"{top}/metadata.yaml" in names and any(n.endswith(".mcap") for n in names)
    zf.extractall(into)
    return into / top


def test_a_recording_exports_as_a_ros2_bag_archive(rec_server, tmp_path):
    live = rec_server
    with httpx.Client(base_url=live.http_url, timeout=60) as http:
        rec = http.post("/api/recordings", json={"name": "tobag"}).json()
        r = http.post(f"/api/recordings/{rec['id']}/export", json={"format": "ros2bag"})
        assert r.status_code == 409 and "in progress" in r.json()["detail"]
        run(stream(live.operator_url, 120))
        info = http.post(f"/api/recordings/{rec['id']}/stop").json()
        r = http.post(f"/api/recordings/{rec['id']}/export", json={"format": "ros2bag"})
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/zip"
        assert f'{rec["id"]}-ros2bag.zip' in r.headers["content-disposition"]
        r_tgz = http.post(f"/api/recordings/{rec['id']}/export", json={"format": "ros2bag", "archive": "tar.gz"})
        assert r_tgz.status_code == 200 and r_tgz.headers["content-type"] == "application/gzip"
        with tarfile.open(fileobj=io.BytesIO(r_tgz.content)) as tf:
            assert f"{rec['id']}-ros2bag/metadata.yaml" in tf.getnames()
        assert http.post("/api/recordings/nosuch/export", json={"format": "ros2bag"}).status_code == 404

    bag = bag_from_zip(r.content, f"{rec['id']}-ros2bag", tmp_path)
    source = live.service.settings.recordings_dir / info["file"]
    targets = recorded(source, "/robot/target")
    frames = recorded(source, "/operator/frame")
    n = len(targets)
    assert n == info["messages"]["/robot/target"]
    assert sorted(covered([m for _, m in targets])) == list(range(120))  # each frame mapped or superseded
    got: dict[str, list] = {}
    with Reader(bag) as reader:
        for conn, timestamp, raw in reader.messages():
            got.setdefault(conn.topic, []).append((timestamp, JAZZY.deserialize_cdr(raw, conn.msgtype)))
    assert {t: len(m) for t, m in got.items()} == {
        "/joint_states": n, "/tf": n, "/joint_trajectory_controller/joint_trajectory": n,
        "/operator/joint_states": len(frames)}
    assert [t for t, _ in got["/joint_states"]] == sorted(t for t, _ in targets)
    assert [t for t, _ in got["/operator/joint_states"]] == sorted(t for t, _ in frames)
    by_time = dict(targets)
    for timestamp, msg in got["/joint_states"]:  # the measured arm the service recorded beside each target
        np.testing.assert_array_equal(msg.position, by_time[timestamp]["q_measured"])
        np.testing.assert_array_equal(msg.velocity, by_time[timestamp]["dq_measured"])
    for timestamp, msg in got["/joint_trajectory_controller/joint_trajectory"]:
        np.testing.assert_array_equal(msg.points[0].positions, by_time[timestamp]["q"])


def test_lerobot_stays_the_default_and_the_formats_options_do_not_mix(rec_server):
    live = rec_server
    directory = live.service.settings.recordings_dir
    with httpx.Client(base_url=live.http_url, timeout=60) as http:
        rec = http.post("/api/recordings", json={"name": "both"}).json()
        run(stream(live.operator_url, 60))
        http.post(f"/api/recordings/{rec['id']}/stop")
        url = f"/api/recordings/{rec['id']}/export"
        for body in (None, {"fps": 20}, {"format": "lerobot", "task": "wave"}):  # requests as before
            r = http.post(url, json=body) if body is not None else http.post(url)
            assert r.status_code == 200, r.text
            assert f"{rec['id']}-lerobot/meta/info.json" in zipfile.ZipFile(io.BytesIO(r.content)).namelist()
        for body, fragment in (({"format": "ros2bag", "fps": 20}, "fps: not an option of the ros2bag export"),
                               ({"format": "ros2bag", "task": "x"}, "task: not an option of the ros2bag export"),
                               ({"format": "lerobot", "ticks": 2}, "ticks: not an option of the lerobot export"),
                               ({"format": "ros2bag", "ticks": 3}, "less than or equal to 2"),
                               ({"format": "rosbag"}, "'lerobot' or 'ros2bag'")):
            r = http.post(url, json=body)
            assert r.status_code == 422 and fragment in json.dumps(r.json()["detail"]), (body, r.text)
        assert http.post(url, json={"format": "ros2bag", "ticks": 2}).status_code == 200

        # a calibration recording is a bag too (and not a LeRobot episode)
        calib = http.post("/api/recordings", json={"name": "calib", "kind": "calibration"}).json()
        run(stream(live.operator_url, 30))
        http.post(f"/api/recordings/{calib['id']}/stop")
        r = http.post(f"/api/recordings/{calib['id']}/export", json={"format": "ros2bag"})
        assert r.status_code == 200, r.text
        r = http.post(f"/api/recordings/{calib['id']}/export")
        assert r.status_code == 400 and "'calibration' recording" in r.json()["detail"]

        # the LeRobot export's refusals: another robot, cut by a crash (unless allow_partial)
        make_recording(directory, "panda", robot="panda", n=20)
        r = http.post("/api/recordings/panda-20260101T000000Z/export", json={"format": "ros2bag"})
        assert r.status_code == 400 and "robot 'panda', the export is of 'gen3'" in r.json()["detail"]
        _, data = make_recording(directory, "cut", n=200, crash_after=100)
        crashed = directory / "cut-20260101T000000Z.mcap"
        crashed.write_bytes(data["crashed"])
        r = http.post("/api/recordings/cut-20260101T000000Z/export", json={"format": "ros2bag"})
        assert r.status_code == 400 and "incomplete" in r.json()["detail"]
        assert repair(crashed)
        r = http.post("/api/recordings/cut-20260101T000000Z/export", json={"format": "ros2bag"})
        assert r.status_code == 400 and "cut short by a crash" in r.json()["detail"]
        r = http.post("/api/recordings/cut-20260101T000000Z/export", json={"format": "ros2bag", "allow_partial": True})
        assert r.status_code == 200, r.text

        schema = http.get("/openapi.json").json()
    body = schema["paths"]["/api/recordings/{rec_id}/export"]["post"]["requestBody"]["content"]["application/json"]
    assert "ExportRecording" in json.dumps(body["schema"])
    model = schema["components"]["schemas"]["ExportRecording"]["properties"]
    assert model["format"]["enum"] == ["lerobot", "ros2bag"] and model["format"]["default"] == "lerobot"
    assert model["ticks"]["minimum"] == 1 and model["ticks"]["maximum"] == 2
