"""Retraining jobs (the console's retrain, the calibration fine-tune) keep the base bundle's mapper method: the
loss terms through the decoder are optimised, and the child bundle records the method for its own children."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from app.learning.bundle import load_bundle, new_bundle, save_bundle
from app.learning.jobs import run_training_job
from app.learning.mapper import MapperConfig
from app.learning.training import mapper as mapper_training
from app.learning.training.losses import PAPER_LOSS, MapperLoss
from app.learning.training.mapper import METHODS, MapperTraining, method_of, train_mapper
from app.learning.training.vae import VAETraining, train_vae
from tests.learning.synthetic import operator_pairs

torch.set_num_threads(1)
LATENT = 10


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    p = operator_pairs(1500, seed=21)
    vae, _ = train_vae((p["windows"], p["split"]), training=VAETraining(steps=120, batch=256, eval_every=120),
                       progress=False)
    mapper, _ = train_mapper(p, vae, MapperConfig(outputs=LATENT, dropout=0.1), steps=40,
                             training=MapperTraining(eval_every=1000), progress=False)
    return p, vae, mapper


@pytest.fixture
def pairs_file(models, tmp_path, monkeypatch) -> Path:
    """The job's base pairs (data/operator_profile1.safetensors) as synthetic pairs in a temporary data dir."""
    from app.learning.operator_dataset import default_path
    from app.learning.pairs import write_demo_pairs

    p = models[0]
    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path / "data"))
    assert not default_path(1).exists()
    return write_demo_pairs(tmp_path / "demo.mcap", p["angles"][:800], p["windows"][:800])


def _bundle(models, tmp_path: Path, training: dict) -> Path:
    _, vae, mapper = models
    return save_bundle(new_bundle(vae, mapper, None, training=training), tmp_path / "base.safetensors")


def _spy_on_the_loss(monkeypatch) -> list[tuple[MapperLoss, int, float, float]]:
    """Wrap the mapper trainer's `mapper_loss`: per loss evaluation (its MapperLoss, target columns, total, latent MAE part)."""
    calls: list[tuple[MapperLoss, int, float, float]] = []
    real = mapper_training.mapper_loss

    def spy(vae, loss, robot):
        targets_of, fn = real(vae, loss, robot)

        def wrapped(z, y):
            total = fn(z, y)
            calls.append((loss, y.shape[1], float(total.detach()), float(F.l1_loss(z.detach(), y[:, :LATENT]))))
            return total
        return targets_of, wrapped

    monkeypatch.setattr(mapper_training, "mapper_loss", spy)
    return calls


def test_a_fine_tune_optimises_the_base_methods_terms_through_the_decoder(models, pairs_file, tmp_path,
                                                                          monkeypatch):
    method = METHODS["default"]
    base = _bundle(models, tmp_path, {"method": asdict(method)})
    calls = _spy_on_the_loss(monkeypatch)
    spec = {"kind": "mapper", "base_bundle": str(base), "recordings": [str(pairs_file)], "include_base_pairs": False,
            "steps": 30, "out_dir": str(tmp_path / "out")}
    child = load_bundle(run_training_job(spec, lambda r: None, lambda: False))
    assert calls and all(c[0] == method.loss for c in calls)
    # latent (10) + the command step's joints (7), tool position (3) and approach axis (3) in the targets
    assert {c[1] for c in calls} == {LATENT + 7 + 3 + 3}
    # and in the loss: every evaluation is the latent MAE plus a positive joint + tool part
    assert min(total - latent for _, _, total, latent in calls) > 1e-3
    assert child.metadata["training"]["mapper"]["loss"] == asdict(method.loss)
    kept = method_of(child.metadata)
    assert kept.loss == method.loss and kept.dropout == method.dropout and kept.training == method.training


def test_a_bundle_without_a_method_record_fine_tunes_on_the_latent_loss(models, pairs_file, tmp_path, monkeypatch):
    base = _bundle(models, tmp_path, {})
    assert method_of(load_bundle(base).metadata).loss == PAPER_LOSS
    calls = _spy_on_the_loss(monkeypatch)
    spec = {"kind": "mapper", "base_bundle": str(base), "recordings": [str(pairs_file)], "include_base_pairs": False,
            "steps": 10, "out_dir": str(tmp_path / "out")}
    run_training_job(spec, lambda r: None, lambda: False)
    assert calls and {c[1] for c in calls} == {LATENT}
    assert all(abs(total - latent) < 1e-6 for _, _, total, latent in calls)


def test_method_of_reads_a_recorded_method_back():
    for m in METHODS.values():
        back = method_of({"training": {"method": asdict(m)}})
        assert back == m
    assert method_of({"mapper_config": {"dropout": 0.3}}).dropout == 0.3

