"""`embody replay` and `embody bridge xsens` as a user runs them."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np

from app.cli import main
from app.operator.angles import ANGLE_NAMES
from app.sources.xsens_protocol import build_datagram, right_arm_items
from tests.waiting import wait_until


def _csv(path, n=12, rate=60.0):
    rows = [",".join(["time", *ANGLE_NAMES])]
    for i in range(n):
        rows.append(",".join([f"{i / rate:.5f}"] + [f"{5 * np.sin(i / 5 + j):.4f}" for j in range(12)]))
    path.write_text("\n".join(rows) + "\n")
    return path


def test_replay_command_streams_a_file_and_prints_a_summary(operator_server, tmp_path, capsys):
    path = _csv(tmp_path / "take.csv")
    code = main(["replay", str(path), "--url", operator_server.url, "--no-progress", "--start", "0.05"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert len(operator_server.frames) == 9  # frames from t >= 0.05 s: 3..11
    assert "frames sent: 9 of 9" in out and "errors the server returned: 0" in out
    assert "timing error vs the file's timestamps: median" in out


def test_replay_command_reports_a_bad_file_and_an_unreachable_server(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,foo\n0,1\n")
    assert main(["replay", str(bad), "--no-progress"]) == 2
    assert "lacks the angle column(s) jRightT4Shoulder_x" in capsys.readouterr().err
    with socket.socket() as s:  # bound and never listening: the port stays ours and refuses connections
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        assert main(["replay", str(_csv(tmp_path / "ok.csv")), "--url", f"ws://127.0.0.1:{port}/ws/operator"]) == 1
    assert "cannot connect" in capsys.readouterr().err


def test_bridge_command_forwards_datagrams_until_interrupted(operator_server):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "bridge", "xsens", "--udp-port", "0",
                             "--url", operator_server.url, "--status-every", "0.2"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "listening for MVN joint angles" in line, line
        udp_port = int(re.search(r"on udp 127\.0\.0\.1:(\d+)", line).group(1))  # the port the OS gave it
        assert udp_port != 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"MXTP02" + bytes(30), ("127.0.0.1", udp_port))  # first, so it is read before the stop
            for k in range(10):
                s.sendto(build_datagram(k, right_arm_items(np.full(12, float(k)))), ("127.0.0.1", udp_port))
                time.sleep(0.005)
        wait_until(lambda: len(operator_server.frames) >= 10, 5, interval=0.02, what="the 10 frames forwarded")
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert [f["angles"][0] for _, f in operator_server.frames] == [float(k) for k in range(10)]
    assert "frames sent: 10" in out and "1 other message types" in out


def test_looping_replay_stops_on_ctrl_c_with_its_summary(operator_server, tmp_path):
    path = _csv(tmp_path / "take.csv", n=30)
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "replay", str(path), "--loop", "--no-progress",
                             "--url", operator_server.url], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    wait_until(lambda: len(operator_server.frames) >= 45, interval=0.02, what="45 frames: into the second pass")
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "stopped early: interrupted" in out and "loops)" in out
    seqs = [f["seq"] for _, f in operator_server.frames]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 45


def test_replay_with_realtime_sends_from_a_raised_thread(operator_server, tmp_path):
    """`--realtime` (a source on the service's machine): the sending loop's thread raised as `embody serve
    --realtime` raises the control path's, in its own process so this test's thread stays ordinary."""
    path = _csv(tmp_path / "take.csv")
    out = subprocess.run([sys.executable, "-m", "app.cli", "replay", str(path), "--url", operator_server.url,
                          "--no-progress", "--realtime"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    policy = re.search(r"^priority: (\w+)$", out.stdout, re.M)
    assert policy is not None, out.stdout
    try:  # what this machine permits: a thread of our own tries FIFO the way raise_priority does
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        permitted = "fifo"
    except PermissionError:
        permitted = None
    if permitted:
        assert policy.group(1) == "fifo"
    assert len(operator_server.frames) == 12
