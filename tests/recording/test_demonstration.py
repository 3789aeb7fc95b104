"""Demonstration takes against a real server with a simulated operator (profile 3, not the training person):
pairs are stored, a mapper fine-tune on them is validated and activated, and the output moves toward the
demonstrated robot poses for those frames."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import httpx
import numpy as np
import pytest
import websockets

from app.operator.profiles import get_profile
from app.recording import topics
from app.recording.store import read_messages
from tests.waiting import wait_until

LAG_S = 0.35  # the simulated person's reaction lag behind the robot


class SimulatedOperator:
    """Profile 3 mimicking whatever the robot does in demonstration mode, `LAG_S` late, at 60 Hz."""

    def __init__(self, live, profile: int = 3) -> None:
        self.live = live
        self.profile = get_profile(profile)
        self.history: list[tuple[float, np.ndarray]] = [(0.0, np.array(live.service.description.start))]
        self.sent = 0
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.rng = np.random.default_rng(3)

    def __enter__(self) -> SimulatedOperator:
        self._thread.start()
        # A person puts the suit on before calibration starts: the first take must not begin unwatched.
        assert self._connected.wait(timeout=20), "the simulated operator did not connect"
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    async def _watch(self, robot) -> None:
        while not self._stop.is_set():
            try:
                msg = json.loads(await asyncio.wait_for(robot.recv(), 0.2))
            except TimeoutError:
                continue
            if msg.get("type") == "target":
                self.history.append((time.monotonic(), np.array(msg["q"])))

    async def _main(self) -> None:
        async with websockets.connect(self.live.robot_url) as robot, \
                websockets.connect(self.live.operator_url) as op:
            await op.recv()
            self._connected.set()
            watcher = asyncio.create_task(self._watch(robot))
            t0 = time.monotonic()
            seq = 0
            while not self._stop.is_set():
                now = time.monotonic()
                seen = [q for t, q in self.history if t <= now - LAG_S] or [self.history[0][1]]
                angles = self.profile.pose(seen[-1]) + 0.3 * self.rng.standard_normal(12)
                await op.send(json.dumps({"type": "frame", "seq": seq, "t": now - t0,
                                          "angles": [float(a) for a in angles]}))
                seq += 1
                self.sent = seq
                await asyncio.sleep(max(0.0, t0 + seq / 60.0 - time.monotonic()))
            watcher.cancel()


def _on_loop(service, coro, timeout: float = 60.0):
    return asyncio.run_coroutine_threadsafe(coro, service._loop).result(timeout)


def _joint_error_deg(pipeline, angles: np.ndarray, windows: np.ndarray) -> float:
    """Mean |output - demonstrated q| (deg) over the pairs; the demonstrated q is the window's first step."""
    q_demo = np.arctan2(windows[:, 0, 7:], windows[:, 0, :7])
    out = np.array([pipeline(a) for a in angles])
    diff = np.angle(np.exp(1j * (out - q_demo)))  # wrapped: continuous joints may differ by whole turns
    return float(np.rad2deg(np.abs(diff)).mean())


def test_a_take_can_be_discarded_and_bad_requests_are_refused(rec_server):
    service = rec_server.service
    session = service.demonstrations
    with pytest.raises(KeyError, match="unknown action"):
        _on_loop(service, session.play("no-such-action"))
    with pytest.raises(ValueError, match="outside the training range"):
        _on_loop(service, session.play(via_deg=[[0, 90, 0, -60, 0, -30, 0], [170, 90, 0, -60, 0, -30, 0]]))
    with pytest.raises(ValueError, match="no finished take"):
        session.keep()
    take = _on_loop(service, session.play(via_deg=[[0, 90, 0, -60, 0, -30, 0], [20, 90, 0, -60, 0, -30, 0]]))
    assert take.finished and len(take.robot_q) > 100 and service.mode == "teleop"
    assert session.state == "review"
    with pytest.raises(ValueError, match="operator frames"):  # nobody mimicked: no pairs to keep
        session.keep()
    session.discard()
    assert session.state == "idle" and session.take is None
    assert service.settings.recordings_dir.exists() and not list(service.settings.recordings_dir.glob("*.mcap"))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_calibration_takes_then_mapper_fine_tune_moves_the_output_toward_the_demonstrations(rec_server):
    from app.learning.pairs import load_pairs_from_recordings
    from app.teleop.calibration import Calibration, calibration_actions

    live = rec_server
    service = live.service
    base_id = service.active.id
    base_pipeline = service.active.pipeline
    actions = tuple(a for a in calibration_actions() if not a.startswith(("internal", "supination", "wrist")))[:4]
    calib = Calibration(service, "profile3", actions=actions, steps=600)
    with SimulatedOperator(live) as operator:
        job_id = _on_loop(service, calib.run(), timeout=120)
    assert operator.sent > 600 and calib.state == "training" and len(calib.recordings) == len(actions)

    # Each take is a demonstration MCAP with frames, robot targets and 40 Hz pairs (window 2 x 14, latent).
    paths = [service.settings.recordings_dir / f for f in calib.recordings]
    first = list(read_messages(paths[0]))
    meta = next(m for t, _, m in first if t == topics.META)
    assert meta["kind"] == "calibration" and meta["action"] == actions[0] and 0.1 < meta["lag_s"] < 1.0  # true 0.35 s + delays
    pairs = [m for t, _, m in first if t == topics.DEMO_PAIR]
    assert len(pairs) > 80 and len(pairs[0]["window"]) == 2 and len(pairs[0]["window"][0]) == 14
    assert len(pairs[0]["latent"]) == 10
    ts = np.array([p["t"] for p in pairs])
    np.testing.assert_allclose(np.diff(ts), 1 / 40, atol=1e-6)

    angles, windows = load_pairs_from_recordings(paths)
    before = _joint_error_deg(base_pipeline, angles, windows)

    job = service.training.get(job_id)
    wait_until(lambda: job.state != "running", 240, interval=0.5, what="the fine-tune to end")
    assert job.state == "succeeded", job.error
    retrain = job.metrics["retrain"]
    assert retrain["after"]["joint_mae_deg"] < retrain["before"]["joint_mae_deg"]  # held-out pairs
    assert service.active.id == base_id  # stored, not activated

    r = httpx.post(f"{live.http_url}/api/models/{job.bundle_id}/activate", timeout=30)
    assert r.status_code == 200, r.text
    assert service.active.id == job.bundle_id and service.previous_model_id == base_id
    after = _joint_error_deg(service.active.pipeline, angles, windows)
    lags = [next(m for t, _, m in read_messages(p, [topics.META]))["lag_s"] for p in paths]
    print(f"profile-3 demonstration frames: joint error {before:.2f} deg before, {after:.2f} deg after; "
          f"estimated lags {', '.join(f'{x:.2f}' for x in lags)} s")
    assert after < 0.7 * before, (before, after)
