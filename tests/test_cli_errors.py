"""Every `embody` subcommand, given a bad argument, says what is wrong in one line on stderr and exits non-zero,
through the real entry point in a subprocess (no traceback, nothing written)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import app.cli

MISSING_BUNDLE = "missing.safetensors"

#: (arguments, a fragment of the one line) per subcommand; each fails before any work starts.
CASES: list[tuple[list[str], str]] = [
    (["dataset", "robot", "--robot", "nosuch", "-n", "1"], "unknown robot 'nosuch'; registered robots: gen3"),
    (["dataset", "operator", "--bundle", MISSING_BUNDLE], f"{MISSING_BUNDLE}: no such bundle file"),
    (["train", "vae", "--dataset", "missing.safetensors"], "missing.safetensors does not exist"),
    (["train", "mapper", "--bundle", MISSING_BUNDLE], f"{MISSING_BUNDLE}: no such bundle file"),
    (["train", "baseline", "--bundle", MISSING_BUNDLE], f"{MISSING_BUNDLE}: no such bundle file"),
    (["train", "default", "--steps", "many"], "argument --steps: invalid int value: 'many'"),
    (["evaluate", "--bundle", MISSING_BUNDLE], f"{MISSING_BUNDLE}: no such bundle file"),
    (["serve", "--port", "abc"], "argument --port: invalid int value: 'abc'"),
    (["serve", "--port", "70000", "--no-viser"], "--port: Input should be less than or equal to 65535"),
    (["serve", "--host", "0.0.0.0", "--no-viser"], "refusing to bind 0.0.0.0"),
    (["serve", "--smoothing", "kalman"], "invalid choice: 'kalman'"),
    (["replay", "missing.mcap"], "missing.mcap: no such file"),
    (["bridge", "xsens", "--udp-port", "abc"], "argument --udp-port: invalid int value"),
    (["experiment", "reach", "--participants", "9"], "unknown operator profile '9'; profiles: 1, 2, 3, 4"),
    (["robot", "info", "--robot", "nosuch"], "unknown robot 'nosuch'"),
    (["robot", "urdf", "--out", "no/such/folder/gen3.urdf"], "No such file or directory"),
    (["export", "lerobot", "missing", "--out", "dataset"], "missing: no such MCAP file"),
    (["export", "ros2bag", "missing", "--out", "bags"], "missing: no such MCAP file"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
]


def _embody() -> list[str]:
    script = Path(sys.executable).with_name("embody")
    return [str(script)] if script.exists() else [sys.executable, "-m", "app.cli"]


def test_every_subcommand_has_a_case():
    parser = app.cli.build_parser()
    (commands,) = [a for a in parser._actions if a.dest == "command"]
    assert set(commands.choices) == {args[0] for args, _ in CASES[:-1]}


@pytest.mark.parametrize(("args", "fragment"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_a_bad_argument_is_one_line_on_stderr_and_a_nonzero_exit(tmp_path, args, fragment):
    env = {**os.environ, "EMBODY_MODELS_DIR": str(tmp_path / "models"),
           "EMBODY_RECORDINGS_DIR": str(tmp_path / "recordings"), "EMBODY_PORT": "1"}
    proc = subprocess.run([*_embody(), *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert len(lines) == 1, proc.stderr
    prog = "embody" if args == ["frobnicate"] else "embody " + args[0]
    assert lines[0].startswith(prog) and fragment in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "a failed command left files behind"
