"""Recordings against a real server: round trip, replay, crash safety. The `/api/recordings` route's own tests
(never overwrite, bad requests, unknown ids, the token) are in tests/api/routes/test_recordings.py."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import websockets

from app.recording import topics
from app.recording.store import is_complete, read_messages
from tests.live import DEFAULT_BUNDLE
from tests.recording.bundles import ensure_bundle
from tests.teleop.helpers import covered, frame, wave
from tests.waiting import async_wait_until, wait_until

ROOT = Path(__file__).resolve().parents[2]


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


async def stream(url: str, n: int, rate_hz: float = 100.0, start_seq: int = 0,
                 angles: list[list[float]] | None = None, service=None) -> list[float]:
    """Send `n` frames at `rate_hz`; returns the wall-clock send time of each. With the in-process `service`,
    returns once its target for the last frame is in (without it, 0.1 s after the last frame)."""
    sent = []
    async with websockets.connect(url) as op:
        await op.recv()  # welcome
        t0 = time.perf_counter()
        for i in range(n):
            delay = t0 + i / rate_hz - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            seq = start_seq + i
            await op.send(frame(seq, angles[i] if angles is not None else wave(seq), t=i / rate_hz))
            sent.append(time.time())
        if service is None:
            await asyncio.sleep(0.1)  # a service in another process: nothing here to wait on
        else:
            await async_wait_until(lambda: service.live.snapshot.seq >= start_seq + n - 1,
                                   what=f"the service's target for the last of the {n} frames")
    return sent


def test_recording_round_trip_is_valid_mcap_and_replay_reproduces_the_targets(rec_server):
    live = rec_server
    with httpx.Client(base_url=live.http_url) as http:
        r = http.post("/api/recordings", json={"name": "session1", "kind": "teleop"})
        assert r.status_code == 201, r.text
        rec = r.json()
        assert rec["recording"] and rec["file"].startswith("session1-") and rec["file"].endswith(".mcap")
        run(stream(live.operator_url, 150, service=live.service))
        r = http.post(f"/api/recordings/{rec['id']}/stop")
        assert r.status_code == 200, r.text
        info = r.json()
        assert info["complete"] is True
        assert info["messages"][topics.OPERATOR_FRAME] == 150
        assert info["messages"][topics.ROBOT_STATE] >= 50  # 50 Hz over >= 1.5 s
        listing = http.get("/api/recordings").json()
        assert [x["id"] for x in listing] == [rec["id"]] and listing[0]["recording"] is False
        data = http.get(f"/api/recordings/{rec['id']}").content

    path = live.service.settings.recordings_dir / rec["file"]
    assert data == path.read_bytes()
    # A valid MCAP: the seeking reader with its summary, JSON channels with JSON schemas.
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == sum(info["messages"].values())
        chans = {c.topic: c for c in summary.channels.values()}
        assert {topics.META, topics.OPERATOR_FRAME, topics.ROBOT_TARGET, topics.ROBOT_STATE} <= set(chans)
        for c in chans.values():
            assert c.message_encoding == "json"
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["type"] == "object"
    meta = next(m for t, _, m in read_messages(path, [topics.META]))
    assert meta["name"] == "session1" and meta["kind"] == "teleop" and meta["model_id"] == live.service.active.id
    targets = [m for _, _, m in read_messages(path, [topics.ROBOT_TARGET])]
    assert all(len(t["q"]) == 7 and len(t["tool"]["xyz"]) == 3 for t in targets)
    assert sorted(covered(targets)) == list(range(150))  # every frame mapped, or superseded within its tick

    # Replay with SOURCES' reader (what `embody replay` plays) through the same model, evaluated independently of
    # the service (the float64 torch modules loaded from the bundle file, not the service's compiled pipeline),
    # and a fresh safety filter with the same settings, armed where the recording's first robot state was and fed
    # at the recorded receive times: the same raw targets, and the same sent targets, to rounding.
    from app.learning.bundle import load_bundle
    from app.learning.fast_inference import TorchPipeline
    from app.robots.safety import SafetyConfig, SafetyFilter
    from app.sources.mcap_source import read_mcap

    track = read_mcap(path)
    assert track.angles.shape == (150, 12)
    service = live.service
    bundle = load_bundle(DEFAULT_BUNDLE)
    assert bundle.id == meta["model_id"]
    raw_of_frame = TorchPipeline(bundle, double=True).batch(track.angles)  # frames in seq order, 0..149
    replayed_raw = raw_of_frame[[t["seq"] for t in targets]]
    np.testing.assert_allclose(replayed_raw, [t["q_raw"] for t in targets], atol=1e-9)
    # The servo loop filters on its fixed tick: each target's tick, and between two targets the ticks that held
    # the previous one (the filter steps toward it, the watchdog still counting from the last fresh frame).
    s = service.settings
    safety = SafetyFilter(service.description, SafetyConfig(position_margin=s.position_margin,
                                                            velocity_scale=s.velocity_scale,
                                                            watchdog_timeout=s.watchdog_timeout))
    first_state = next(m for _, _, m in read_messages(path, [topics.ROBOT_STATE]))
    period = 1.0 / service.servo.ready.rate_hz
    ticks = [t["tick"] for t in targets]
    safety.arm(np.array(first_state["q"]), (ticks[0] - 1) * period)  # at rest there, a tick before the first
    replayed = []
    for k, (q_raw, tick) in enumerate(zip(replayed_raw, ticks, strict=True)):
        for held in range(ticks[k - 1] + 1, tick) if k else ():
            safety.filter(replayed_raw[k - 1], held * period, fresh=False)
        replayed.append(safety.filter(q_raw, tick * period).q)
    np.testing.assert_allclose(replayed, [t["q"] for t in targets], atol=1e-9)
    assert np.ptp(replayed, axis=0).max() > 0.01  # the robot moved: the comparison is not of constants


SERVER_SCRIPT = """
import sys, uvicorn
from app.core.config import Settings
from app.main import create_app
settings = Settings(port=0, viser=False, models_dir=sys.argv[1], recordings_dir=sys.argv[2])
config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=0, log_level="warning", ws_ping_interval=None)
server = uvicorn.Server(config)
import threading, time
def report():
    while not server.started:
        time.sleep(0.02)
    print(server.servers[0].sockets[0].getsockname()[1], flush=True)
threading.Thread(target=report, daemon=True).start()
server.run()
"""


def test_sigkill_while_recording_loses_at_most_one_second(tmp_path):
    models, recordings = tmp_path / "models", tmp_path / "recordings"
    ensure_bundle(models)
    recordings.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", SERVER_SCRIPT, str(models), str(recordings)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        port = int(proc.stdout.readline())
        base = f"http://127.0.0.1:{port}"
        rec = httpx.post(base + "/api/recordings", json={"name": "crash"}, timeout=10).json()
        sent = run(stream(f"ws://127.0.0.1:{port}/ws/operator", 300, rate_hz=100.0))
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    path = recordings / rec["file"]
    assert not is_complete(path)  # no footer: the process died mid-recording
    seqs = [m["seq"] for _, _, m in read_messages(path, [topics.OPERATOR_FRAME])]
    assert seqs == list(range(len(seqs)))  # nothing out of order or missing before the cut
    must_have = sum(1 for t in sent if t <= killed_at - 1.0)
    assert len(seqs) >= must_have, f"kept {len(seqs)} frames, frames sent more than 1 s before the kill: {must_have}"
    lost_s = (len(sent) - len(seqs)) / 100.0
    print(f"SIGKILL while recording: {len(seqs)} of {len(sent)} frames kept, {lost_s:.2f} s lost")
    assert lost_s <= 1.0

    # The next server start closes the file (empty summary), and every MCAP reader then opens it.
    from mcap.reader import make_reader

    from app.recording.store import RecordingStore

    assert RecordingStore(recordings).repair_all() == [rec["id"]]
    assert is_complete(path)
    with open(path, "rb") as fh:
        frames = [m for _, c, m in make_reader(fh).iter_messages() if c.topic == topics.OPERATOR_FRAME]
    assert len(frames) == len(seqs)


def test_embody_replay_plays_a_recording_back_into_the_service(rec_server):
    """The CLI a user runs: `embody replay FILE` streams the recorded frames at their timestamps; the service
    answers them with the same raw targets the original session got."""
    live = rec_server
    with httpx.Client(base_url=live.http_url) as http:
        rec = http.post("/api/recordings", json={"name": "original"}).json()
        run(stream(live.operator_url, 120, service=live.service))
        http.post(f"/api/recordings/{rec['id']}/stop")
        replayed = http.post("/api/recordings", json={"name": "replayed"}).json()
        targets_before = live.service.counters["targets"]
        path = live.service.settings.recordings_dir / rec["file"]
        proc = subprocess.run([sys.executable, "-m", "app.cli", "replay", str(path), "--url", live.operator_url,
                               "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=60,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert proc.returncode == 0, proc.stdout + proc.stderr
        # the service may still be answering the last frames the CLI sent
        wait_until(lambda: live.service.counters["targets"] >= targets_before + 120, what="the replay's targets")
        http.post(f"/api/recordings/{replayed['id']}/stop")
    original = [m for _, _, m in read_messages(path, [topics.ROBOT_TARGET])]
    again = [m for _, _, m in read_messages(live.service.settings.recordings_dir / replayed["file"],
                                            [topics.ROBOT_TARGET])]
    assert len(again) == len(original) == 120
    np.testing.assert_allclose([t["q_raw"] for t in again], [t["q_raw"] for t in original], atol=1e-6)
    # at the recorded pace: the replayed frames span the original's duration
    span = lambda ms: (ms[-1]["recv_t"] - ms[0]["recv_t"])  # noqa: E731
    assert abs(span(again) - span(original)) < 0.15
