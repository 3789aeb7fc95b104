"""Bundles: a round trip keeps every weight; every kind of bad file is refused with a message naming why."""

from __future__ import annotations

import io
import json
import pickle
import struct

import pytest
import torch
from safetensors.torch import save

from app.core.errors import BundleError
from app.learning.bundle import (
    ModelBundle,
    load_bundle,
    load_bundle_bytes,
    new_bundle,
    read_metadata,
    save_bundle,
    to_bytes,
)
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.angles import ANGLE_NAMES

torch.manual_seed(0)


def _bundle(**kw) -> ModelBundle:
    return new_bundle(GRUVAE(VAEConfig()), LatentMapper(MapperConfig()), DirectBaseline(),
                      dataset_hashes={"robot": "abc"}, metrics={"vae_test_mae_deg": 0.9}, **kw)


def _parts(data: bytes) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    from safetensors.torch import load

    (n,) = struct.unpack("<Q", data[:8])
    return load(data), json.loads(data[8:8 + n])["__metadata__"]


def _rebuild(data: bytes, *, tensors=None, meta=None) -> bytes:
    t, m = _parts(data)
    if tensors:
        t.update(tensors)
    if meta:
        m.update(meta)
    return save({k: v for k, v in t.items() if v is not None}, metadata=m)


def test_round_trip_keeps_weights_metadata_and_id(tmp_path):
    b = _bundle(parent="0123abcd4567")
    path = save_bundle(b, tmp_path / "m.safetensors")
    loaded = load_bundle(path, expected_robot="gen3")
    assert loaded.id == b.id and len(loaded.id) == 12
    assert loaded.robot == "gen3"
    assert loaded.metadata["angle_names"] == list(ANGLE_NAMES)
    assert loaded.metadata["command_step"] == 0
    assert loaded.metadata["parent"] == "0123abcd4567"
    assert loaded.metadata["metrics"] == {"vae_test_mae_deg": 0.9}
    assert loaded.metadata["joint_names"] == [f"joint_{i}" for i in range(1, 8)]
    for name in ("vae", "mapper", "baseline"):
        for (k, a), (_, c) in zip(getattr(b, name).state_dict().items(), getattr(loaded, name).state_dict().items(),
                                  strict=True):
            assert torch.equal(a, c), f"{name}.{k}"
    assert not loaded.vae.training
    raw = read_metadata(path)
    assert raw["format"] == "embody-bundle" and raw["version"] == "1"


def test_metadata_is_stored_as_strings_for_other_tools(tmp_path):
    _, meta = _parts(to_bytes(_bundle()))
    assert meta["command_step"] == "0"
    assert json.loads(meta["joint_names"])[0] == "joint_1"
    assert json.loads(meta["vae_config"]) == {"features": 14, "steps": 2, "hidden": 28, "latent": 10, "layers": 2}
    assert meta["parent"] == ""


def test_vae_only_bundle_loads_without_mapper():
    b = new_bundle(GRUVAE(VAEConfig()))
    loaded = load_bundle_bytes(to_bytes(b))
    assert loaded.mapper is None and loaded.baseline is None


def test_save_never_overwrites_unless_asked(tmp_path):
    path = save_bundle(_bundle(), tmp_path / "m.safetensors")
    with pytest.raises(FileExistsError):
        save_bundle(_bundle(), path)
    save_bundle(_bundle(), path, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["m.safetensors"]  # no temporary file left


def test_garbage_bytes_are_refused():
    with pytest.raises(BundleError, match="not a safetensors bundle"):
        load_bundle_bytes(b"hello, this is not a model at all" * 10)
    with pytest.raises(BundleError, match="only 3 bytes"):
        load_bundle_bytes(b"abc")


def test_a_pickle_is_refused_without_being_unpickled():
    class Boom:
        def __reduce__(self):
            return (exec, ("raise SystemExit('unpickled!')",))

    with pytest.raises(BundleError, match="pickle"):
        load_bundle_bytes(pickle.dumps(Boom()))
    buf = io.BytesIO()
    torch.save({"w": torch.zeros(3)}, buf)
    with pytest.raises(BundleError, match="zip archive"):
        load_bundle_bytes(buf.getvalue())


def test_wrong_shape_is_named():
    data = _rebuild(to_bytes(_bundle()), tensors={"mapper.net.0.weight": torch.zeros(32, 20)})
    with pytest.raises(BundleError, match=r"mapper\.net\.0\.weight has shape \[32, 20\], the config needs \[32, 24\]"):
        load_bundle_bytes(data)


def test_missing_and_unexpected_tensors_are_named():
    data = _rebuild(to_bytes(_bundle()), tensors={"vae.to_mu.bias": None})
    with pytest.raises(BundleError, match=r"missing tensor\(s\): vae\.to_mu\.bias"):
        load_bundle_bytes(data)
    data = _rebuild(to_bytes(_bundle()), tensors={"vae.extra": torch.zeros(2)})
    with pytest.raises(BundleError, match=r"unexpected tensor\(s\).*vae\.extra"):
        load_bundle_bytes(data)


def test_config_that_disagrees_with_the_weights_is_refused():
    data = _rebuild(to_bytes(_bundle()), meta={"vae_config": json.dumps(
        {"features": 14, "steps": 2, "hidden": 32, "latent": 10, "layers": 2})})
    with pytest.raises(BundleError, match="mapper_config maps 24 -> 10|has shape"):
        load_bundle_bytes(data)
    data = _rebuild(to_bytes(_bundle()), meta={"vae_config": json.dumps({"features": 14, "wings": 2})})
    with pytest.raises(BundleError, match="vae_config.*does not describe a VAEConfig"):
        load_bundle_bytes(data)


def test_foreign_or_unknown_robot_is_refused():
    data = to_bytes(_bundle())
    with pytest.raises(BundleError, match="bundle is for robot 'gen3', expected 'panda'"):
        load_bundle_bytes(data, expected_robot="panda")
    with pytest.raises(BundleError, match="unknown robot 'r2d2'; registered robots: gen3"):
        load_bundle_bytes(_rebuild(data, meta={"robot": "r2d2"}))
    names = json.dumps([f"j{i}" for i in range(7)])
    with pytest.raises(BundleError, match="joint_names .* do not match robot 'gen3'"):
        load_bundle_bytes(_rebuild(data, meta={"joint_names": names}))


def test_angle_names_must_match_the_operator_contract():
    names = list(ANGLE_NAMES)
    names[0], names[1] = names[1], names[0]
    with pytest.raises(BundleError, match="angle_names .* differ from the operator contract"):
        load_bundle_bytes(_rebuild(to_bytes(_bundle()), meta={"angle_names": json.dumps(names)}))


def test_foreign_format_version_and_oversize_are_refused():
    data = to_bytes(_bundle())
    with pytest.raises(BundleError, match="format is 'other', expected 'embody-bundle'"):
        load_bundle_bytes(_rebuild(data, meta={"format": "other"}))
    with pytest.raises(BundleError, match="version '2'"):
        load_bundle_bytes(_rebuild(data, meta={"version": "2"}))
    with pytest.raises(BundleError, match=f"bundle is {len(data)} bytes, more than the 1000 allowed"):
        load_bundle_bytes(data, max_bytes=1000)
    plain = save({"x": torch.zeros(2)})
    with pytest.raises(BundleError, match="format is None"):
        load_bundle_bytes(plain)


def test_edited_weights_no_longer_match_the_id_and_nan_is_refused():
    data = to_bytes(_bundle())
    t, _ = _parts(data)
    w = t["vae.to_mu.weight"].clone()
    w[0, 0] += 1.0
    with pytest.raises(BundleError, match="does not match the content"):
        load_bundle_bytes(_rebuild(data, tensors={"vae.to_mu.weight": w}))
    w[0, 0] = float("nan")
    with pytest.raises(BundleError, match="vae.to_mu.weight holds NaN"):
        load_bundle_bytes(_rebuild(data, tensors={"vae.to_mu.weight": w}))
    with pytest.raises(BundleError, match="float64"):
        load_bundle_bytes(_rebuild(data, tensors={"vae.to_mu.weight": t["vae.to_mu.weight"].double()}))


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(BundleError, match="no such bundle file"):
        load_bundle(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(BundleError, match="bad.safetensors: not a safetensors bundle"):
        load_bundle(bad)


def test_a_valid_bundle_whose_first_byte_is_0x80_is_not_mistaken_for_a_pickle():
    """The first 8 bytes are the header length: a length of 128 mod 256 starts the file with 0x80."""
    b = _bundle()
    data = to_bytes(b)
    (n,) = struct.unpack("<Q", data[:8])
    pad = (128 - n % 256) % 256
    padded = _rebuild(data, meta={"padding": "x" * pad})
    if padded[0] != 0x80:  # safetensors may align the header itself; search a padding that gives 0x80
        for extra in range(1, 512):
            padded = _rebuild(data, meta={"padding": "x" * extra})
            if padded[0] == 0x80:
                break
    assert padded[0] == 0x80
    assert load_bundle_bytes(padded).id == b.id


def test_the_shipped_default_bundle_loads_for_gen3_with_every_model_and_its_metrics():
    from app.core.paths import models_dir

    path = models_dir() / "default.safetensors"
    assert path.is_file(), f"{path} is tracked: it must be there"
    assert path.stat().st_size < 1_000_000
    b = load_bundle(path, expected_robot="gen3")
    assert b.mapper is not None and b.baseline is not None
    m = b.metadata["metrics"]
    assert len(m["vae_test_joint_mae_deg"]) == len(m["vae_test_step0_joint_mae_deg"]) == 7
    assert "pipeline_joint_mae_deg" in m and "baseline_joint_mae_deg" in m
    assert b.metadata["dataset_hashes"]["robot"] and b.metadata["dataset_hashes"]["operator_profile1"]
