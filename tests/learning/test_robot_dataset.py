"""The robot trajectory dataset: deterministic, unit features, overlapping windows, inside the ranges."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.errors import DatasetError
from app.learning.dataset_io import save_dataset
from app.learning.robot_dataset import (
    FORMAT,
    generate_robot_dataset,
    load_robot_dataset,
    save_robot_dataset,
)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 20-trajectory set written and loaded back."""
    arrays, metadata = generate_robot_dataset(n=20, seed=7, workers=1, progress=False)
    path = tmp_path_factory.mktemp("ds") / "robot.safetensors"
    digest = save_robot_dataset(arrays, metadata, path)
    return load_robot_dataset(path), digest


def test_same_seed_gives_the_same_content_hash_whatever_the_worker_count(small, tmp_path):
    ds, digest = small
    arrays, metadata = generate_robot_dataset(n=20, seed=7, workers=2, progress=False)
    assert save_robot_dataset(arrays, metadata, tmp_path / "again.safetensors") == digest == ds.content_hash
    other, _ = generate_robot_dataset(n=20, seed=8, workers=1, progress=False)
    assert not np.array_equal(other["q"][:5], ds.q[:5])


def test_shapes_dtypes_and_metadata(small):
    ds, _ = small
    assert ds.windows.dtype == np.float32 and ds.windows.shape[1:] == (2, 14)
    assert ds.split.dtype == np.uint8 and ds.traj_id.dtype == np.int32
    assert ds.q.dtype == np.float32 and ds.q.shape[1] == 7
    assert ds.traj_offsets.dtype == np.int64 and ds.traj_offsets.shape == (21,)
    assert ds.start_end_poses.shape == (20, 2, 6)
    counts = ds.metadata["counts"]
    assert counts["trajectories"] == 20 and sum(counts["windows"].values()) == len(ds.windows)
    assert counts["trajectories_per_split"] == {"train": 16, "val": 2, "test": 2}
    assert ds.metadata["seed"] == 7 and ds.metadata["robot"] == "gen3" and ds.metadata["rate_hz"] == 10.0
    assert ds.metadata["ranges_deg"][1] == pytest.approx([60.0, 120.0])
    # one window per consecutive pair of samples in every trajectory
    assert len(ds.windows) == int(np.sum(np.diff(ds.traj_offsets) - 1))


def test_windows_are_unit_cos_sin_pairs(small):
    ds, _ = small
    norm = ds.windows[..., :7] ** 2 + ds.windows[..., 7:] ** 2
    assert np.max(np.abs(norm - 1.0)) < 1e-5


def test_consecutive_windows_overlap_within_a_trajectory(small):
    ds, _ = small
    same = ds.traj_id[1:] == ds.traj_id[:-1]
    assert same.sum() > 100
    assert np.array_equal(ds.windows[:-1][same, 1], ds.windows[1:][same, 0])
    # and a window is the features of two consecutive stored joint vectors
    q = ds.trajectory(3).astype(np.float64)
    first = int(np.flatnonzero(ds.traj_id == 3)[0])
    assert np.allclose(ds.windows[first, 0, :7], np.cos(q[0]), atol=1e-6)
    assert np.allclose(ds.windows[first, 1, 7:], np.sin(q[1]), atol=1e-6)


def test_every_joint_angle_is_inside_the_training_ranges(small, gen3):
    ds, _ = small
    lo, hi = gen3.training_bounds()
    assert np.all(ds.q >= lo - 1e-5) and np.all(ds.q <= hi + 1e-5)


def test_samples_are_10_hz_within_the_velocity_limit(small, gen3):
    ds, _ = small
    for i in range(ds.n_trajectories):
        speed = np.abs(np.diff(ds.trajectory(i).astype(np.float64), axis=0)) * 10.0
        assert np.all(speed <= np.array(gen3.velocity_limits) * 1.05)


def test_start_and_end_poses_are_the_fk_of_the_trajectory_ends(small, kin):
    ds, _ = small
    import pinocchio as pin

    for i in (0, 11):
        q = ds.trajectory(i).astype(np.float64)
        for end, qe in ((0, q[0]), (1, q[-1])):
            pose = kin.tool_pose(qe)
            xyz, rpy = ds.start_end_poses[i, end, :3], ds.start_end_poses[i, end, 3:]
            assert np.linalg.norm(pose.translation - xyz) < 1e-3
            err = pin.log3(pose.rotation.T @ pin.rpy.rpyToMatrix(*rpy.astype(np.float64)))
            assert np.linalg.norm(err) < 0.01


def test_splits_are_disjoint_by_trajectory(small):
    ds, _ = small
    owners = [set(ds.traj_id[ds.split == code].tolist()) for code in range(3)]
    assert all(owners)
    assert not (owners[0] & owners[1]) and not (owners[0] & owners[2]) and not (owners[1] & owners[2])
    assert len(ds.split_windows("train")) + len(ds.split_windows("val")) + len(ds.split_windows("test")) == len(
        ds.windows)
    with pytest.raises(ValueError, match="splits: train, val, test"):
        ds.split_windows("validation")


def test_corrupted_file_raises_dataset_error(small, tmp_path):
    ds, _ = small
    path = tmp_path / "bad.safetensors"
    path.write_bytes(ds.path.read_bytes())
    data = bytearray(path.read_bytes())
    data[-8:] = b"\x00\x01\x02\x03\x04\x05\x06\x07"  # flip bytes of the last array
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="hash mismatch"):
        load_robot_dataset(path)
    path.write_bytes(b"not a safetensors file")
    with pytest.raises(DatasetError, match="not a readable"):
        load_robot_dataset(path)
    with pytest.raises(DatasetError, match="does not exist"):
        load_robot_dataset(tmp_path / "missing.safetensors")


def test_a_file_missing_an_array_raises_dataset_error(tmp_path):
    path = tmp_path / "partial.safetensors"
    save_dataset(path, {"windows": np.zeros((3, 2, 14), np.float32)}, {}, fmt=FORMAT, version=1)
    with pytest.raises(DatasetError, match="lacks the arrays split"):
        load_robot_dataset(path)
