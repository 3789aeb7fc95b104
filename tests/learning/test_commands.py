"""The learning commands through `embody`'s own parser (`app.cli.main`), at tiny sizes: `embody dataset robot`
on a few trajectories, `embody train default` with a few steps, then `embody evaluate` on the bundle it wrote."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from app.cli import main
from app.learning.bundle import load_bundle
from app.learning.evaluation import cli as evaluate_module
from app.learning.robot_dataset import load_robot_dataset


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_dataset_robot_then_train_default_then_evaluate_through_the_cli(tmp_path, monkeypatch, capsys):
    torch.set_num_threads(1)
    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("EMBODY_MODELS_DIR", str(tmp_path / "models"))

    # embody dataset robot: its default path under EMBODY_DATA_DIR, where train default looks for it
    assert main(["dataset", "robot", "-n", "12", "--seed", "3", "--workers", "1"]) == 0
    data = tmp_path / "data" / "robot_trajectories.safetensors"
    out = capsys.readouterr().out
    ds = load_robot_dataset(data)
    assert f"wrote {data}" in out and f"content hash {ds.content_hash}" in out
    assert "12 trajectories" in out and ds.windows.shape[1:] == (2, 14)

    # embody train default: every stage's steps from --steps (the VAE, the mapper and the baseline)
    bundle_path = tmp_path / "models" / "default.safetensors"
    assert main(["train", "default", "--steps", "40", "--threads", "1", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    bundle = load_bundle(bundle_path, expected_robot="gen3")
    assert f"wrote {bundle_path} (bundle {bundle.id})" in out
    assert bundle.mapper is not None and bundle.baseline is not None
    meta = bundle.metadata
    assert meta["dataset_hashes"]["robot"] == ds.content_hash
    assert meta["training"]["command"] == "embody train default" and meta["training"]["seed"] == 1
    for stage in ("vae", "mapper", "baseline"):
        assert meta["training"][stage]["final"]["step"] == 40, (stage, meta["training"][stage]["final"])
    assert (tmp_path / "data" / "operator_profile1.safetensors").is_file()
    assert np.isfinite(meta["metrics"]["pipeline_joint_mae_deg"])

    # embody evaluate on that bundle: the CLI's arguments reach evaluate(); the sizes inside are cut down
    # (the full run is bench/bench_evaluation.py's), everything else is the real report
    real = evaluate_module.evaluate
    seen = {}

    def small(bundle_path, out_dir, **kwargs):
        seen.update(kwargs, bundle_path=bundle_path, out_dir=out_dir)
        kwargs.update(robot_dataset=ds, compare_vae={}, profiles=(1,), actions=_few_actions(), novel=2,
                      sweep_poses=0, reach_wide=0, reach_starts=2, reach_steps=20, progress=False)
        return real(bundle_path, out_dir, **kwargs)

    monkeypatch.setattr(evaluate_module, "evaluate", small)
    report_dir = tmp_path / "eval"
    assert main(["evaluate", "--out", str(report_dir), "--trials", "20", "--seed", "2", "--reach-targets", "3"]) == 0
    out = capsys.readouterr().out
    assert seen["bundle_path"] == bundle_path and seen["trials"] == 20 and seen["seed"] == 2 and seen["reach_targets"] == 3
    assert f"wrote {report_dir / 'report.md'}" in out
    metrics = json.loads((report_dir / "metrics.json").read_text())
    for target in metrics["targets"]:
        verdict = "PASS" if target["passed"] else "MISS"
        assert f"{verdict}  {target['name']}: {target['measured']:.2f} {target['unit']}" in out
    assert bundle.id in (report_dir / "report.md").read_text()


def _few_actions() -> list:
    from app.learning.operator_dataset import split_actions
    from app.operator.actions import ACTIONS

    codes = split_actions(0)
    return [a for a in ACTIONS if codes[a.id] == 0][:2] + [a for a in ACTIONS if codes[a.id] == 2][:2]
