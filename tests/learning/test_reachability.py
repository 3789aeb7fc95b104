"""Reachability: the search finds the tool poses a pipeline can reach inside its ranges, and only those."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.learning.bundle import new_bundle
from app.learning.fast_inference import FastPipeline
from app.learning.input_ranges import InputRanges
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.reachability import (
    DifferentiablePipeline,
    breakdown,
    held_out_configurations,
    inside_training_ranges,
    reachability,
    wide_configurations,
)
from app.learning.vae import GRUVAE, VAEConfig
from app.robots import gen3
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics

torch.set_num_threads(1)

START = np.deg2rad(np.array(gen3.START_DEG))
#: The first two angles drive J1 and J2 (deg for deg) about the start configuration; the rest do nothing.
RANGES = InputRanges(np.r_[-10.0, -10.0, np.full(10, -1.0)], np.r_[10.0, 10.0, np.full(10, 1.0)], "test")


class TwoJoints(torch.nn.Module):
    """A differentiable pipeline whose image is known: J1 and J2 follow the first two angles, the other joints
    stay at the start configuration."""

    def forward(self, angles_deg: torch.Tensor) -> torch.Tensor:
        q = torch.as_tensor(START, dtype=angles_deg.dtype).repeat(len(angles_deg), 1)
        return q + torch.nn.functional.pad(torch.deg2rad(angles_deg[:, :2]), (0, 5))


def two_joints(angles_deg: np.ndarray) -> np.ndarray:
    """The served twin of `TwoJoints`, with the clamp every served pipeline applies."""
    a = RANGES.clamp(angles_deg)
    q = np.tile(START, (len(a), 1))
    q[:, :2] += np.deg2rad(a[:, :2])
    return q


def _targets(j1_j2_deg: list[tuple[float, float]]) -> np.ndarray:
    q = np.tile(START, (len(j1_j2_deg), 1))
    q[:, :2] += np.deg2rad(np.array(j1_j2_deg, dtype=float))
    return q


def test_the_poses_inside_the_image_are_reached_and_those_outside_are_not():
    inside = [(0.0, 0.0), (7.0, -4.0), (-9.0, 9.0), (3.0, 8.5)]
    outside = [(25.0, 0.0), (0.0, -30.0), (-20.0, 20.0)]  # 10-20 deg beyond the ranges: 10+ cm away
    r = reachability(TwoJoints(), two_joints, RANGES, _targets(inside + outside), starts=2, steps=120, seed=1)
    assert r.reached_axis.tolist() == [True] * 4 + [False] * 3
    assert r.reached_pose.tolist() == [True] * 4 + [False] * 3
    assert np.all(r.axis_cm[:4] < 0.1) and np.all(r.axis_cm[4:] > 3.0)
    # the search never leaves the ranges (the served pipeline would clamp what it found)
    assert np.all(r.angles >= RANGES.low - 1e-5) and np.all(r.angles <= RANGES.high + 1e-5)
    s = r.summary()
    assert s["targets"] == 7 and s["reached_axis"] == pytest.approx(4 / 7)


def test_the_full_pose_is_stricter_than_the_tool_axis():
    """With only J7 free, the tool's axis (J7's own axis at the start configuration) never changes: a target
    turned about it by 40 deg is reached on the axis criterion and not on the full orientation."""

    class SpinOnly(torch.nn.Module):
        def forward(self, a: torch.Tensor) -> torch.Tensor:
            q = torch.as_tensor(START, dtype=a.dtype).repeat(len(a), 1)
            return q + torch.nn.functional.pad(torch.deg2rad(a[:, :1]), (6, 0))

    def served(a: np.ndarray) -> np.ndarray:
        q = np.tile(START, (len(a), 1))
        q[:, 6] += np.deg2rad(RANGES.clamp(a)[:, 0])
        return q

    target = START.copy()
    target[6] += np.deg2rad(40.0)
    r = reachability(SpinOnly(), served, RANGES, target[None], starts=2, steps=100)
    assert r.reached_axis.tolist() == [True] and r.reached_pose.tolist() == [False]
    assert r.pose_deg[0] == pytest.approx(30.0, abs=0.5)  # the range ends 10 deg short: 30 deg remain


def test_the_differentiable_pipeline_is_the_served_one_inside_the_ranges():
    torch.manual_seed(0)
    vae = GRUVAE(VAEConfig())
    bundle = new_bundle(vae, LatentMapper(MapperConfig(outputs=10)), DirectBaseline())
    rng = np.random.default_rng(0)
    for base in (False, True):
        served = FastPipeline(bundle, use_baseline=base)
        a = rng.uniform(served.ranges.low, served.ranges.high, size=(50, 12))
        with torch.no_grad():
            q = DifferentiablePipeline(bundle, base)(torch.as_tensor(a, dtype=torch.float32)).double().numpy()
        np.testing.assert_allclose(np.angle(np.exp(1j * (q - served.batch(a)))), 0.0, atol=1e-4)


class _Dataset:
    def __init__(self, q: np.ndarray, split: np.ndarray) -> None:
        f = np.concatenate([np.cos(q), np.sin(q)], axis=1)
        self.windows = np.stack([f, f], axis=1).astype(np.float32)
        self.split = split


def test_the_held_out_targets_are_test_split_configurations_inside_the_training_ranges():
    rng = np.random.default_rng(0)
    lo = np.deg2rad([r[0] for r in gen3.TRAINING_RANGES_DEG])
    hi = np.deg2rad([r[1] for r in gen3.TRAINING_RANGES_DEG])
    q = rng.uniform(lo - 0.05, hi + 0.05, size=(400, 7))
    split = np.repeat([0, 2], 200)
    picked = held_out_configurations(_Dataset(q, split), n=30, seed=0)
    held = q[200:][inside_training_ranges(q[200:])]
    assert len(picked) == 30 and len({tuple(np.round(p, 5)) for p in picked}) == 30
    assert inside_training_ranges(picked).all()
    assert all(np.any(np.all(np.abs(held - p) < 1e-5, axis=1)) for p in picked)  # from the test split only
    assert len(held_out_configurations(_Dataset(q, split), n=10_000, seed=0)) == len(held)


def test_the_wider_set_lies_within_the_limits_clear_of_the_workcell_in_front():
    from app.robots.collision_guard import make_guard

    desc = get_robot("gen3")
    kin, guard = Kinematics(desc), make_guard(desc)
    q = wide_configurations(20, seed=3)
    assert q.shape == (20, 7)
    assert np.all(np.abs(q[:, [1, 3, 5]]) <= np.array(desc.upper)[[1, 3, 5]])
    for c in q:
        x, _, z = kin.tool_position(c)
        assert x > 0 and z > 0 and np.all(guard.distances(c) > 0)
    assert not inside_training_ranges(q).all()  # it is wider than the paper's ranges


def test_the_breakdown_counts_every_target_once_per_region():
    r = reachability(TwoJoints(), two_joints, RANGES, _targets([(0.0, 0.0), (5.0, 5.0), (40.0, 0.0)]),
                     starts=2, steps=60)
    for region, rows in breakdown(r).items():
        assert sum(row["targets"] for row in rows) == 3, region
        reached = sum(row["reached_axis"] * row["targets"] for row in rows)
        assert reached == pytest.approx(r.reached_axis.sum()), region
