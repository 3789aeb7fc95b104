"""Recordings with known content for the export tests (LeRobot, ROS 2 bags): written by the real recorder, at
chosen log times."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from app.recording import topics
from app.recording.recorder import Recorder
from tests.waiting import wait_until

T0_NS = 1_760_000_000_000_000_000


def make_recording(directory: Path, name: str, *, kind: str = "teleop", robot: str = "gen3", n: int = 400,
                   rate_hz: float = 200.0, dof: int = 7, measured: bool = False, frame_lag_ns: int = 0,
                   extra_meta: dict | None = None, seed: int = 0, crash_after: int | None = None,
                   dynamics: bool = False) -> tuple[Path, dict]:
    """A stopped recording of `n` targets and `n` operator frames at `rate_hz`; returns its path and what it
    holds: log times (ns) and values per stream. With `measured`, each target carries the measured pose beside
    the sent one, and with `dynamics` (and `measured`) the measured velocities and torques too. With
    `crash_after`, also the file's bytes as a crash would have left them once that many pairs were written and
    flushed ("crashed")."""
    rng = np.random.default_rng(seed)
    path = directory / f"{name}-20260101T000000Z.mcap"
    rec = Recorder(path, name=name, kind=kind, meta={"robot": robot, "model_id": f"bundle-{name}",
                                                     **(extra_meta or {})})
    period = int(1e9 / rate_hz)
    t_target = T0_NS + np.arange(n, dtype=np.int64) * period + rng.integers(0, period // 4, n)
    t_frame = t_target - period // 2 + frame_lag_ns
    q = np.cumsum(rng.normal(0, 0.01, (n, dof)), axis=0)
    q_measured = q - 0.001 if measured else q
    angles = np.cumsum(rng.normal(0, 0.5, (n, 12)), axis=0)
    xyz = rng.uniform(-0.5, 0.5, (n, 3))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    xyz_measured = xyz + 0.002 if measured else xyz
    dq_measured = rng.normal(0, 0.1, (n, dof))
    tau = rng.normal(0, 5.0, (n, dof))
    crashed = None
    for i in range(n):
        if i == crash_after:
            wait_until(lambda i=i: rec.counts.get(topics.ROBOT_TARGET, 0) >= i, what=f"{i} targets recorded")
            time.sleep(rec.flush_s * 2)  # the writer has flushed them
            crashed = path.read_bytes()
        rec.add(topics.OPERATOR_FRAME, {"type": "frame", "seq": i, "t": i / rate_hz, "angles": angles[i].tolist(),
                                        "recv_t": i / rate_hz}, int(t_frame[i]))
        msg = {"type": "target", "seq": i, "q": q[i].tolist(), "q_raw": q[i].tolist(),
               "tool": {"xyz": xyz[i].tolist(), "quat_wxyz": quat[i].tolist()}, "latency_us": 50, "safety": []}
        if measured:  # as the service sends them: the measured pose beside the commanded one
            msg["q_measured"] = q_measured[i].tolist()
            msg["tool_measured"] = {"xyz": xyz_measured[i].tolist(), "quat_wxyz": quat[i].tolist()}
            if dynamics:
                msg["dq_measured"], msg["tau"] = dq_measured[i].tolist(), tau[i].tolist()
        rec.add(topics.ROBOT_TARGET, msg, int(t_target[i]))
    rec.stop()
    return path, {"t_target": t_target, "t_frame": t_frame, "q": q, "q_measured": q_measured, "angles": angles,
                  "tool": np.hstack([xyz_measured, quat]), "dq_measured": dq_measured, "tau": tau,
                  "crashed": crashed}


def expected_frames(data: dict[str, np.ndarray], fps: int) -> dict[str, np.ndarray]:
    """What the export must hold: frames at fps from the first moment both streams exist, each the newest
    value at or before it (computed here independently of the exporter, in float seconds)."""
    t_tgt = data["t_target"] / 1e9
    t_frm = data["t_frame"] / 1e9
    start, end = max(t_tgt[0], t_frm[0]), min(t_tgt[-1], t_frm[-1])
    times = []
    k = 0
    while start + k / fps <= end + 1e-9:
        times.append(start + k / fps)
        k += 1
    times = np.array(times)
    it = np.array([np.nonzero(t_tgt <= t + 1e-9)[0][-1] for t in times])
    jf = np.array([np.nonzero(t_frm <= t + 1e-9)[0][-1] for t in times])
    return {"action": data["q"][it], "observation.state": data["q_measured"][it],
            "observation.operator": data["angles"][jf], "observation.tool": data["tool"][it],
            "timestamp": np.arange(len(times)) / fps}
