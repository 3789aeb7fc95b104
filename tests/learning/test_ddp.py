"""The training code runs unchanged under torchrun with 2 processes (DDP, gloo on CPU)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = """
import json, sys
sys.path.insert(0, {root!r})
import torch
torch.set_num_threads(1)
from safetensors.torch import save_file
from app.learning.training.loop import distributed
from app.learning.training.vae import VAETraining, train_vae
from tests.learning.synthetic import robot_windows

windows, split, _ = robot_windows(2000, seed=1)
vae, info = train_vae((windows, split), training=VAETraining(steps=50, batch=256, eval_every=10, warmup=5),
                      seed=0, progress=False)
d = distributed()
save_file({{k: v.contiguous() for k, v in vae.state_dict().items()}}, f"{out}/rank{{d.rank}}.safetensors")
with open(f"{out}/rank{{d.rank}}.json", "w") as fh:
    json.dump({{"world": info["world"], "history": info["history"]}}, fh)
torch.distributed.destroy_process_group()
"""


@pytest.mark.timeout(300)
def test_two_process_ddp_ends_with_identical_weights_and_a_falling_loss(tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT.format(root=str(ROOT), out=str(tmp_path)))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    from safetensors.torch import load_file

    w0, w1 = load_file(tmp_path / "rank0.safetensors"), load_file(tmp_path / "rank1.safetensors")
    assert w0.keys() == w1.keys()
    for k in w0:
        assert (w0[k] == w1[k]).all(), f"{k} differs between ranks"
    for rank in (0, 1):
        info = json.loads((tmp_path / f"rank{rank}.json").read_text())
        assert info["world"] == 2
        losses = [row["loss"] for row in info["history"]]
        assert len(losses) == 5
        assert losses[-1] < losses[0]
    # the ranks drew different batches: their running losses differ
    h0 = json.loads((tmp_path / "rank0.json").read_text())["history"]
    h1 = json.loads((tmp_path / "rank1.json").read_text())["history"]
    assert h0[0]["loss"] != h1[0]["loss"]
