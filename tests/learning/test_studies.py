"""Method studies: figures of given pipelines, their spread over runs, and demonstration-time prefixes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.learning.operator_dataset import split_actions
from app.learning.studies import (
    FIGURES,
    PAIR_RATE_HZ,
    StudyData,
    current_method,
    data_efficiency,
    demonstration,
    demonstration_pool,
    efficiency_figure,
    efficiency_table,
    mapping_figures,
    seed_spread,
    spread,
    spread_table,
)
from app.learning.sweeps import nominal_pipeline
from app.learning.training.mapper import as_pairs
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.actions import ACTIONS
from app.operator.model import human_to_robot


def few_actions() -> list:
    codes = split_actions(0)
    return [a for c in (0, 1, 2) for a in [x for x in ACTIONS if codes[x.id] == c][:3]]


@pytest.fixture(scope="module")
def data():
    return StudyData.build(seed=0, profiles=(2,), novel=1, actions=few_actions())


def offset_trainer(pairs, seed: int) -> dict:
    """The nominal inverse with a seed-dependent J1 offset of `seed` deg (so the spread is known)."""
    def pipe(angles):
        q = human_to_robot(np.asarray(angles, float))
        q[:, 0] += np.deg2rad(float(seed))
        return q

    return {"nominal": nominal_pipeline, "offset": pipe}


def test_the_nominal_inverse_is_measured_on_every_figure(data):
    figs = mapping_figures({"nominal": nominal_pipeline}, data, sweep_poses=10)["nominal"]
    assert set(figs) == {k for k, *_ in FIGURES}
    assert 0.0 < figs["heldout_tool_median"] < 5.0 and figs["heldout_cos"] > 0.95
    assert figs["inside_dominant"] == 100.0 and figs["inside_spin_p95"] == pytest.approx(0.0, abs=1e-9)
    assert figs["sweep_targets_met"] >= 31


def test_spread_is_mean_and_range_over_seeds(data):
    runs = seed_spread(offset_trainer, [0, 2, 4], data, sweep_poses=0)
    agg = spread(runs)
    assert set(agg) == {"nominal", "offset"} and "inside_dominant" not in agg["nominal"]
    base = agg["nominal"]["heldout_joint_mae"]
    assert base[1] == base[2] == pytest.approx(base[0])  # the same pipeline every run: no spread
    mean, lo, hi = agg["offset"]["heldout_joint_mae"]
    values = [r["offset"]["heldout_joint_mae"] for r in runs]
    assert len(set(values)) == 3 and lo < mean < hi
    assert (mean, lo, hi) == pytest.approx((np.mean(values), min(values), max(values)))
    table = spread_table(agg, 3)
    assert "| figure (3 runs: mean [min, max]) | nominal | offset |" in table
    assert f"{mean:.2f} [{lo:.2f}, {hi:.2f}]" in table
    with pytest.raises(ValueError):
        spread([])


def test_demonstrations_are_nested_prefixes_cut_at_their_minutes(data):
    train_min = float(np.sum(data.p1.split == 0)) / PAIR_RATE_HZ / 60.0
    pool, order = demonstration_pool(data, 2 * train_min)  # needs further random actions
    assert np.sum(pool.split == 0) / PAIR_RATE_HZ / 60.0 >= 2 * train_min
    assert not np.any(pool.split == 2)  # held-out test actions never enter a demonstration
    small, n_small = demonstration(pool, order, 0.5 * train_min)
    large, n_large = demonstration(pool, order, 1.5 * train_min)
    need = 0.5 * train_min * 60 * PAIR_RATE_HZ
    assert np.sum(small.split == 0) >= need and n_small < n_large
    assert np.sum(small.split == 1) == np.sum(large.split == 1) == np.sum(data.p1.split == 1)
    # A prefix: every training pair of the short demonstration is in the long one.
    long_rows = {r.tobytes() for r in large.angles[large.split == 0]}
    assert all(r.tobytes() in long_rows for r in small.angles[small.split == 0])
    with pytest.raises(ValueError, match="fewer than"):
        demonstration(pool, order, 100 * train_min)


def test_data_efficiency_reports_each_length(data, tmp_path):
    calls = []

    def trainer(pairs, seed):
        calls.append(int(np.sum(pairs.split == 0)))
        return {"nominal": nominal_pipeline}

    rows = data_efficiency(trainer, data, (0.05, 0.15), sweep_poses=5)
    assert [r["minutes"] for r in rows] == [0.05, 0.15] and calls[0] < calls[1]
    assert [r["pairs"] for r in rows] == calls and calls[0] >= 0.05 * 60 * PAIR_RATE_HZ
    table = efficiency_table(rows)
    assert table.count("\n") == 3 and "| 0.05 |" in table and "nominal: profile 1 held-out tool median" in table
    efficiency_figure(rows, tmp_path / "eff.png")
    assert (tmp_path / "eff.png").stat().st_size > 5000


def test_the_current_method_trains_the_pipelines_it_names(data):
    torch.manual_seed(0)
    vae = GRUVAE(VAEConfig())
    pairs = as_pairs(data.p1)
    both = current_method(vae, steps=3)(pairs, 0)
    alone = current_method(vae, steps=3, baseline=False)(pairs, 0)
    assert set(both) == {"VAE pipeline", "baseline"} and set(alone) == {"VAE pipeline"}
    q = alone["VAE pipeline"](data.p1.angles[:5])
    assert q.shape == (5, 7) and np.all(np.isfinite(q))
    np.testing.assert_allclose(q, both["VAE pipeline"](data.p1.angles[:5]), atol=1e-9)  # same seed, same mapper
