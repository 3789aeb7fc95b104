"""Training entry points: recordings -> pairs, background jobs (fine-tune, cancel, full), and the CLI."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from app.core.errors import FormatError
from app.learning.bundle import load_bundle, new_bundle, save_bundle
from app.learning.pairs import load_pairs_from_recordings, write_demo_pairs
from app.learning.training.loop import Cancelled
from app.learning.training.mapper import MapperTraining, train_baseline, train_mapper
from app.learning.training.vae import VAETraining, train_vae
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def base_bundle(tmp_path_factory) -> Path:
    """A small trained bundle (VAE, mapper, baseline) on synthetic pairs."""
    torch.manual_seed(0)
    p = operator_pairs(3000, seed=11)
    vae, _ = train_vae((p["windows"], p["split"]), training=VAETraining(steps=300, batch=256, eval_every=300),
                       progress=False)
    t = MapperTraining(eval_every=1000)
    mapper, _ = train_mapper(p, vae, steps=200, training=t, progress=False)
    base, _ = train_baseline(p, steps=200, training=t, progress=False)
    path = tmp_path_factory.mktemp("base") / "base.safetensors"
    return save_bundle(new_bundle(vae, mapper, base), path)


@pytest.fixture
def recording(tmp_path) -> Path:
    p = operator_pairs(1200, seed=12)
    return write_demo_pairs(tmp_path / "demo.mcap", p["angles"], p["windows"], latent=np.zeros((1200, 10)))


def _mcap_with(tmp_path: Path, messages: list[bytes], topic: str = "/demo/pair") -> Path:
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        schema = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic=topic, message_encoding="json", schema_id=schema)
        for i, m in enumerate(messages):
            w.add_message(ch, log_time=i, publish_time=i, data=m)
        w.finish()
    return path


def test_pairs_round_trip_through_an_mcap_recording(recording):
    angles, windows = load_pairs_from_recordings([recording, recording])
    p = operator_pairs(1200, seed=12)
    assert angles.shape == (2400, 12) and windows.shape == (2400, 2, 14)
    assert angles.dtype == np.float32 and windows.dtype == np.float32
    assert np.allclose(angles[:1200], p["angles"], atol=1e-5) and np.allclose(windows[1200:], p["windows"])


def test_bad_recordings_are_named_with_file_and_message(tmp_path):
    good = {"t": 0.0, "angles": [0.0] * 12, "window": [[0.0] * 14, [0.0] * 14], "latent": []}
    short = dict(good, angles=[0.0] * 11)
    with pytest.raises(FormatError, match=r"bad\.mcap: /demo/pair message 1 .*angles must be a list of 12"):
        load_pairs_from_recordings([_mcap_with(tmp_path, [json.dumps(good).encode(), json.dumps(short).encode()])])
    with pytest.raises(FormatError, match=r"message 0 .*angles\[3\] is nan, not a finite number"):
        bad = dict(good, angles=[0.0, 0.0, 0.0, float("nan")] + [0.0] * 8)
        load_pairs_from_recordings([_mcap_with(tmp_path, [json.dumps(bad).encode()])])
    with pytest.raises(FormatError, match=r"window\[1\] must be a list of 14"):
        load_pairs_from_recordings([_mcap_with(tmp_path, [json.dumps(dict(good, window=[[0.0] * 14, [1]]))
                                                          .encode()])])
    with pytest.raises(FormatError, match="message 0 .*Expecting property name"):
        load_pairs_from_recordings([_mcap_with(tmp_path, [b"{not json"])])
    with pytest.raises(FormatError, match="no /demo/pair messages"):
        load_pairs_from_recordings([_mcap_with(tmp_path, [b"{}"], topic="/operator/frame")])
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is no mcap")
    with pytest.raises(FormatError, match="junk.mcap: not a readable MCAP recording"):
        load_pairs_from_recordings([junk])
    with pytest.raises(FormatError, match="missing.mcap: no such recording"):
        load_pairs_from_recordings([tmp_path / "missing.mcap"])


def test_mapper_job_fine_tunes_validates_and_saves_a_child_bundle(base_bundle, recording, tmp_path, monkeypatch):
    from app.learning.jobs import run_training_job

    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path / "no-data"))
    reports: list[dict] = []
    spec = {"kind": "mapper", "base_bundle": str(base_bundle), "recordings": [str(recording)],
            "include_base_pairs": True, "seed": 0, "steps": 400, "out_dir": str(tmp_path / "out")}
    path = Path(run_training_job(spec, reports.append, lambda: False))
    assert path.parent == tmp_path / "out" and path.exists()
    child, base = load_bundle(path), load_bundle(base_bundle)
    assert child.metadata["parent"] == base.id and child.id != base.id
    assert path.name == f"{child.id}.safetensors"
    before, after = child.metadata["metrics"]["retrain"]["before"], child.metadata["metrics"]["retrain"]["after"]
    assert after["latent_mae"] < before["latent_mae"]
    assert after["pairs"] > 100 and len(after["joint_mae_deg_per_joint"]) == 7
    # the VAE is the base's; only the mapper changed
    for k, v in base.vae.state_dict().items():
        assert torch.equal(v, child.vae.state_dict()[k])
    progress = [r["progress"] for r in reports]
    assert progress == sorted(progress) and progress[-1] == 1.0 and len(progress) >= 5
    assert any(r.get("loss") is not None for r in reports)
    assert "recordings" in child.metadata["dataset_hashes"]


def test_cancelled_job_raises_and_leaves_no_file(base_bundle, recording, tmp_path):
    from app.learning.jobs import run_training_job

    calls = {"n": 0}

    def stop_after_some_steps() -> bool:
        calls["n"] += 1
        return calls["n"] > 50

    out = tmp_path / "out"
    spec = {"kind": "mapper", "base_bundle": str(base_bundle), "recordings": [str(recording)],
            "include_base_pairs": False, "steps": 5000, "out_dir": str(out)}
    with pytest.raises(Cancelled):
        run_training_job(spec, lambda r: None, stop_after_some_steps)
    assert not out.exists() or not any(out.iterdir())


def test_job_spec_errors_are_clear(base_bundle, tmp_path):
    from app.learning.jobs import run_training_job

    with pytest.raises(ValueError, match="unknown training kind 'vae'; kinds: mapper, full"):
        run_training_job({"kind": "vae", "base_bundle": str(base_bundle)}, print, lambda: False)
    with pytest.raises(ValueError, match="no training pairs"):
        run_training_job({"kind": "mapper", "base_bundle": str(base_bundle), "include_base_pairs": False,
                          "out_dir": str(tmp_path)}, lambda r: None, lambda: False)


@pytest.mark.timeout(300)
def test_full_job_retrains_the_vae_on_the_robot_dataset(base_bundle, recording, tmp_path, monkeypatch):
    from app.learning.jobs import run_training_job
    from app.learning.robot_dataset import generate_robot_dataset, save_robot_dataset

    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path / "data"))
    arrays, meta = generate_robot_dataset(n=20, seed=3, workers=1, progress=False)
    save_robot_dataset(arrays, meta)
    spec = {"kind": "full", "base_bundle": str(base_bundle), "recordings": [str(recording)], "steps": 200,
            "vae_steps": 200, "out_dir": str(tmp_path / "out")}
    child = load_bundle(run_training_job(spec, lambda r: None, lambda: False))
    base = load_bundle(base_bundle)
    assert child.metadata["parent"] == base.id
    assert not torch.equal(child.vae.to_mu.weight, base.vae.to_mu.weight)
    assert child.baseline is not None and "robot" in child.metadata["dataset_hashes"]
    assert len(child.metadata["metrics"]["vae_test_joint_mae_deg"]) == 7


def test_jobs_module_imports_without_torch_or_side_effects():
    code = "import sys, app.learning.jobs; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


def _args(**kw) -> argparse.Namespace:
    defaults = dict(seed=0, out=None, device="cpu", threads=1, steps=None, batch_size=None, paper_schedule=False,
                    dataset=None, bundle=None, no_anneal=False)
    return argparse.Namespace(**{**defaults, **kw})


def test_cli_trains_a_vae_then_a_mapper_and_a_baseline_into_bundles(tmp_path, monkeypatch, capsys):
    from app.learning.operator_dataset import OperatorDataset, save_operator_dataset
    from app.learning.robot_dataset import generate_robot_dataset, save_robot_dataset
    from app.learning.training.cli import cli_main

    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("EMBODY_MODELS_DIR", str(tmp_path / "models"))
    arrays, meta = generate_robot_dataset(n=20, seed=4, workers=1, progress=False)
    save_robot_dataset(arrays, meta, tmp_path / "robot.safetensors")
    vae_path = tmp_path / "vae.safetensors"
    assert cli_main(_args(train_command="vae", dataset=str(tmp_path / "robot.safetensors"), steps=60,
                          out=str(vae_path))) == 0
    assert "VAE test reconstruction MAE (deg): J1" in capsys.readouterr().out
    assert load_bundle(vae_path).mapper is None

    p = operator_pairs(800, seed=5)
    n = len(p["angles"])
    ds = OperatorDataset(angles=p["angles"], windows=p["windows"], latent=np.full((n, 10), np.nan, np.float32),
                         q=np.zeros((n, 7), np.float32), action_id=np.zeros(n, np.int16), split=p["split"],
                         t=np.zeros(n, np.float32), metadata={"profile": 1})
    pairs_path = tmp_path / "pairs.safetensors"
    save_operator_dataset(ds, pairs_path)
    mapper_path = tmp_path / "with_mapper.safetensors"
    assert cli_main(_args(train_command="mapper", bundle=str(vae_path), dataset=str(pairs_path), steps=50,
                          out=str(mapper_path))) == 0
    with_mapper = load_bundle(mapper_path)
    assert with_mapper.mapper is not None and with_mapper.metadata["parent"] == load_bundle(vae_path).id
    assert "pipeline_joint_mae_deg" in with_mapper.metadata["metrics"]
    assert cli_main(_args(train_command="baseline", bundle=str(mapper_path), dataset=str(pairs_path), steps=50)) == 0
    stored = list((tmp_path / "models").glob("*.safetensors"))
    assert len(stored) == 1
    full = load_bundle(stored[0])
    assert full.mapper is not None and full.baseline is not None
    assert "baseline_joint_mae_deg" in full.metadata["metrics"]


@pytest.fixture(scope="module")
def base_pairs_dir(tmp_path_factory) -> Path:
    """A data dir the jobs build their base pairs (data/operator_profile1.safetensors) in once per module."""
    return tmp_path_factory.mktemp("data")


@pytest.mark.parametrize("fraction", [None, 0.5])
def test_recording_fraction_is_the_share_of_recorded_pairs_in_the_batches_the_loss_sees(
        base_bundle, recording, base_pairs_dir, tmp_path, monkeypatch, fraction):
    from app.learning.jobs import _holdout, run_training_job
    from app.learning.training import mapper as mapper_training

    monkeypatch.setenv("EMBODY_DATA_DIR", str(base_pairs_dir))
    seen: list[torch.Tensor] = []
    optimise = mapper_training.optimise

    def spy(model, *, loss_fn, **kw):
        def recorded(net, idx, step):
            seen.append(idx.clone())
            return loss_fn(net, idx, step)
        return optimise(model, loss_fn=recorded, **kw)

    monkeypatch.setattr(mapper_training, "optimise", spy)
    spec = {"kind": "mapper", "base_bundle": str(base_bundle), "recordings": [str(recording)], "steps": 60,
            "recording_fraction": fraction, "lr": fraction and 1e-3, "out_dir": str(tmp_path / "out")}
    child = load_bundle(run_training_job(spec, lambda r: None, lambda: False))
    # the mapper's training rows: the recordings' train split first, then the base pairs' (jobs._gather_pairs)
    n_rec = int(np.sum(~_holdout(len(load_pairs_from_recordings([recording])[0]), 0)))
    share = float((torch.cat(seen) < n_rec).double().mean())
    n_train = child.metadata["training"]["mapper"]["train_pairs"]
    if fraction is None:
        assert share == pytest.approx(n_rec / n_train, abs=0.03) and share < 0.15  # in proportion: base-heavy
    else:
        assert share == pytest.approx(fraction, abs=0.04)
    assert child.metadata["training"]["job"]["recording_fraction"] == fraction
    assert child.metadata["training"]["mapper"]["schedule"]["lr"] == (1e-3 if fraction else 3e-4)  # the job's lr


def test_recording_fraction_and_lr_are_a_fine_tunes(base_bundle):
    from app.learning.jobs import TrainingSpec

    with pytest.raises(ValueError, match="recording_fraction weighs a mapper fine-tune"):
        TrainingSpec(kind="full", base_bundle=base_bundle, recording_fraction=0.5)
    with pytest.raises(ValueError, match="lr is a mapper fine-tune's"):
        TrainingSpec(kind="full", base_bundle=base_bundle, lr=1e-3)
    with pytest.raises(ValueError, match="less than or equal to 1"):
        TrainingSpec(base_bundle=base_bundle, recording_fraction=1.5)
