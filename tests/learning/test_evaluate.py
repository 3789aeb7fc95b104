"""`embody evaluate`: a small run writes report.md, metrics.json and the figures with the measured numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from app.learning.bundle import new_bundle, save_bundle
from app.learning.evaluation.latent import comparison_vae, interpolation_study
from app.learning.evaluation.run import evaluate
from app.learning.evaluation.targets import Target
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.measures import wrapped_deg
from app.learning.operator_dataset import split_actions
from app.learning.robot_dataset import generate_robot_dataset, load_robot_dataset, save_robot_dataset
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.actions import ACTIONS


@pytest.fixture(scope="module")
def robot_ds(tmp_path_factory):
    arrays, meta = generate_robot_dataset(n=12, seed=3, workers=1, progress=False)
    path = tmp_path_factory.mktemp("robot") / "robot.safetensors"
    save_robot_dataset(arrays, meta, path)
    return load_robot_dataset(path)


@pytest.fixture(scope="module")
def bundle_path(robot_ds, tmp_path_factory):
    torch.manual_seed(0)
    vae = GRUVAE(VAEConfig())
    vae.set_feature_stats(torch.from_numpy(robot_ds.windows))
    bundle = new_bundle(vae, LatentMapper(MapperConfig(outputs=10)), DirectBaseline(),
                        dataset_hashes={"robot": robot_ds.content_hash})
    path = tmp_path_factory.mktemp("bundle") / "tiny.safetensors"
    save_bundle(bundle, path)
    return path


def few_actions() -> list:
    """Two training and two held-out actions (so both splits have frames)."""
    codes = split_actions(0)
    train = [a for a in ACTIONS if codes[a.id] == 0][:2]
    test = [a for a in ACTIONS if codes[a.id] == 2][:2]
    return train + test


def test_a_small_run_writes_the_report_and_figures_with_its_numbers(robot_ds, bundle_path, tmp_path):
    out = tmp_path / "eval"
    m = evaluate(bundle_path, out, trials=40, seed=0, robot_dataset=robot_ds, compare_vae={"no annealing, untrained": (GRUVAE(VAEConfig()), False)},
                 profiles=(1, 2), actions=few_actions(), novel=2, sweep_poses=8, reach_targets=0, progress=False)
    report = (out / "report.md").read_text()
    for name in ("vae_reconstruction.png", "latent_correlation.png", "interpolation.png", "end_to_end.png",
                 "novel_comparison.png"):
        assert (out / name).stat().st_size > 5000, name
        assert f"({name})" in report
    vae_mean = float(np.mean(m["vae"]["joint_mae_deg"]))
    assert f"{vae_mean:.2f} deg" in report
    p1 = m["end_to_end"]["profile 1, test actions"]["pipeline"]
    assert f"{p1['joint_mae_mean_deg']:.2f}" in report and f"{p1['tool_cm_median']:.2f}" in report
    assert "profile 2, all actions" in report and "Direct baseline" in report
    # An untrained model misses every target, and the report says so with the margin.
    assert report.count("MISS (") == 6 and "PASS" not in report
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["targets"][0]["measured"] == pytest.approx(vae_mean)
    assert np.array(saved["studies"]["no annealing, untrained"]["correlation"]).shape == (10, 7)
    assert "J5+J7" in report and "constant beta (no annealing)" in report
    assert m["novel"]["nn_deg_median"] > 0
    sweeps = m["sweeps"]["reports"]
    assert set(sweeps) == {"VAE pipeline", "baseline"} and "## 7. Correspondence sweeps" in report
    assert report.count("| VAE pipeline | inside |") == 6 and report.count("| baseline | edge |") == 6
    assert saved["sweeps"]["reports"]["baseline"]["n_poses"] == 8
    row = sweeps["baseline"].row("inside", "elbow")
    assert f"{100 * row.monotonic:.0f} %" in report


class _LinearDecoder(torch.nn.Module):
    """A stand-in VAE whose decoded joints are known by hand: q_j = mid_j + 0.05 z_j rad for joints 1-7, the
    latent's last three dimensions unused."""

    config = VAEConfig()

    def __init__(self, mid_rad: np.ndarray) -> None:
        super().__init__()
        self.mid = torch.tensor(mid_rad, dtype=torch.float32)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        q = self.mid + 0.05 * z[:, :7]
        step = torch.cat([q.cos(), q.sin()], -1)
        return torch.stack([step, step], 1)


def test_interpolation_study_measures_smoothness_and_correlation():
    from app.operator.model import _RANGE_MID_DEG

    st = interpolation_study(_LinearDecoder(np.deg2rad(_RANGE_MID_DEG)), trials=30, seed=0)
    c = st["correlation"]
    assert c.shape == (10, 7)
    # the study's latent samples, drawn here as it documents them (one fixed start, `trials` ends, 100 steps)
    rng = np.random.default_rng(0)
    z0 = rng.standard_normal(10)
    z1 = rng.standard_normal((30, 10))
    z = (z0 + np.linspace(0, 1, 100)[None, :, None] * (z1 - z0)[:, None, :]).reshape(-1, 10)
    # joint j is linear in latent j, so its correlation with latent i is that of latents i and j (numpy's own)
    np.testing.assert_allclose(c, np.corrcoef(z.T)[:, :7], atol=1e-4)
    np.testing.assert_allclose(np.diag(c[:7]), 1.0, atol=1e-4)
    assert st["selectivity"] == pytest.approx(1.0, abs=1e-4)
    assert st["spread"] == pytest.approx(np.abs(np.corrcoef(z.T)[:, :7]).mean(), abs=1e-4)
    # a linear decoder moves in equal steps: the largest step is the straight line's, to float32 rounding
    assert st["ratio"]["median"] == pytest.approx(1.0, abs=1e-3) and st["ratio"]["p95"] == pytest.approx(1.0, abs=1e-3)
    assert st["jumps_over_10deg"] == 0.0
    # each trial's straight step by hand: 0.05 rad per latent unit times its largest change, over 99 steps
    straight = np.rad2deg(0.05 * np.abs(z1[:, :7] - z0[:7]).max(axis=1)) / 99
    assert st["straight_step_deg_median"] == pytest.approx(np.median(straight), rel=1e-4)
    assert st["max_step_deg"]["max"] == pytest.approx(straight.max(), rel=1e-3)


def test_targets_state_pass_or_miss_and_by_how_much():
    assert Target("x", 0.8, 1.0, "deg").row().endswith("PASS (0.20 deg under) |")
    assert Target("x", 2.5, 2.0, "cm").row().endswith("MISS (0.50 cm over) |")
    assert Target("x", 96.0, 95.0, "%", at_least=True).row().endswith(">= 95 % | 96.00 % | PASS (1.00 % over) |")
    assert Target("x", 90.0, 95.0, "%", at_least=True).row().endswith("MISS (5.00 % under) |")
    assert wrapped_deg(np.deg2rad(179.0), np.deg2rad(-179.0)) == pytest.approx(2.0)


def test_the_comparison_vae_is_trained_once_and_cached(robot_ds, tmp_path, monkeypatch):
    monkeypatch.setenv("EMBODY_DATA_DIR", str(tmp_path))
    vae, settings, where = comparison_vae(robot_ds, anneal=False, steps=5, seed=0, progress=False)
    assert settings["anneal"] is False and settings["steps"] == 5 and "trained now" in where
    again, _, where2 = comparison_vae(robot_ds, anneal=False, steps=5, seed=0, progress=False)
    assert where2.startswith("cached")
    for a, b in zip(vae.state_dict().values(), again.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_the_studies_add_their_sections(robot_ds, bundle_path, tmp_path):
    out = tmp_path / "eval"
    m = evaluate(bundle_path, out, trials=10, seed=0, robot_dataset=robot_ds,
                 compare_vae={"untrained": (GRUVAE(VAEConfig()), False)}, profiles=(1,), actions=few_actions(),
                 novel=1, sweep_poses=4, seeds=2, seed_steps=10, bundles=[bundle_path, bundle_path], demo_minutes=(0.05, 0.1),
                 demo_steps=10, reach_targets=0, progress=False)
    report = (out / "report.md").read_text()
    assert "## 9. Spread over 2 training seeds of the mapper and baseline" in report
    assert "## 9. Spread over 2 bundles" in report and "## 10. Data efficiency" in report
    assert (out / "data_efficiency.png").stat().st_size > 5000 and "(data_efficiency.png)" in report
    seeds, bundles = m["spread"]
    lo, hi = seeds["aggregate"]["VAE pipeline"]["heldout_tool_median"][1:]
    assert lo < hi  # two seeds train two different mappers
    same = bundles["aggregate"]["baseline"]["novel_tool_median"]
    assert same[1] == same[2]  # the same bundle twice: no spread
    assert [r["minutes"] for r in m["data_efficiency"]["rows"]] == [0.05, 0.1]
    saved = json.loads((out / "metrics.json").read_text())
    assert len(saved["spread"][0]["runs_figures"]) == 2


def test_the_reachability_section_reports_what_the_search_measured(robot_ds, bundle_path, tmp_path):
    out = tmp_path / "eval"
    m = evaluate(bundle_path, out, trials=10, seed=0, robot_dataset=robot_ds,
                 compare_vae={"untrained": (GRUVAE(VAEConfig()), False)}, profiles=(1,), actions=few_actions(),
                 novel=0, sweep_poses=0, reach_targets=5, reach_wide=3, reach_starts=2, reach_steps=20,
                 bundles=[bundle_path], progress=False)
    report = (out / "report.md").read_text()
    rc = m["reachability"]
    assert "## 8. Reachability" in report and (out / "reachability.png").stat().st_size > 5000
    assert set(rc["pipelines"]) == {"VAE pipeline", "baseline"} and rc["targets"] == 5 and rc["wide_targets"] == 3
    for label, r in rc["pipelines"].items():
        assert f"| {label} | 5 | {100 * r['reached_axis']:.1f} % | {100 * r['reached_pose']:.1f} % |" in report
        assert len(r["axis_cm"]) == 5 and r["reached_pose"] <= r["reached_axis"] + 1e-9
        assert sum(row["targets"] for row in r["breakdown"]["|J6|"]) == 5
    # the bundle given twice (itself and in --bundles) is measured alike on the same targets
    assert rc["bundles"][0]["VAE pipeline"]["reached_axis"] == rc["pipelines"]["VAE pipeline"]["reached_axis"]
    target = next(t for t in m["targets"] if "reachability" in t["name"])
    assert target["limit"] == 95.0 and target["at_least"]
    assert target["measured"] == pytest.approx(100 * rc["pipelines"]["VAE pipeline"]["reached_axis"])
    assert ">= 95 %" in report
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["reachability"]["pipelines"]["baseline"]["targets"] == 5
