"""Model bundles: one `.safetensors` file with the VAE, the mapper and the baseline plus what they need.

Tensors are named `vae.<param>`, `mapper.<param>`, `baseline.<param>` (the modules' state_dict keys, buffers
included). String metadata (JSON where structured):

    format "embody-bundle", version "1", id (short content hash of weights + configs), created (ISO UTC),
    robot, joint_names, angle_names (app.operator.angles.ANGLE_NAMES), vae_config, mapper_config,
    baseline_config, command_step ("0": the decoded time step sent to the robot), dataset_hashes, training,
    metrics, parent (id of the bundle it was fine-tuned from, or ""), and optionally input_ranges (the operator
    angle ranges the mapper was trained on, app.learning.input_ranges; part of the id when present).

Loading never unpickles anything: the header is parsed as JSON and the tensors read by safetensors. Every tensor
name and shape is checked against the models the configs describe, the angle names against the contract and
the robot and joint names against the robot description; any mismatch raises `BundleError` naming it. The id is
recomputed on load, so an edited file is refused too.
"""

from __future__ import annotations

import hashlib
import json
import struct
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.core.atomic import write_bytes_atomic
from app.core.errors import BundleError, UnknownRobotError
from app.learning.input_ranges import METADATA_KEY as RANGES_KEY
from app.learning.input_ranges import InputRangeError, InputRanges
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig
from app.learning.vae import GRUVAE, VAEConfig
from app.operator.angles import ANGLE_NAMES
from app.robots.description import get_robot

FORMAT = "embody-bundle"
VERSION = "1"
COMMAND_STEP = 0
#: Metadata keys stored as JSON text (the rest are plain strings).
JSON_KEYS = ("joint_names", "angle_names", "vae_config", "mapper_config", "baseline_config", "command_step",
             "dataset_hashes", "dataset_fingerprints", "training", "metrics", "input_ranges")
REQUIRED_KEYS = ("format", "version", "id", "robot", "joint_names", "angle_names", "vae_config")
MAX_HEADER = 1_000_000  # bytes of JSON header a bundle may have


@dataclass
class ModelBundle:
    """A loaded (or freshly trained) bundle; `metadata` holds decoded JSON values."""

    metadata: dict[str, Any]
    vae: GRUVAE
    mapper: LatentMapper | None = None
    baseline: DirectBaseline | None = None
    tensors_hash: str = field(default="", repr=False)

    @property
    def id(self) -> str:
        return str(self.metadata.get("id") or compute_id(self))

    @property
    def robot(self) -> str:
        return str(self.metadata.get("robot", ""))

    def summary(self) -> dict[str, Any]:
        """What listings show: id, robot, created, parent, which models it holds and its metrics."""
        m = self.metadata
        return {"id": self.id, "robot": self.robot, "created": m.get("created", ""), "parent": m.get("parent", ""),
                "has_mapper": self.mapper is not None, "has_baseline": self.baseline is not None,
                "metrics": m.get("metrics", {}), "dataset_hashes": m.get("dataset_hashes", {})}


def new_bundle(vae: GRUVAE, mapper: LatentMapper | None = None, baseline: DirectBaseline | None = None, *,
               robot: str = "gen3", dataset_hashes: dict[str, str] | None = None,
               training: dict[str, Any] | None = None, metrics: dict[str, Any] | None = None,
               parent: str = "", input_ranges: InputRanges | None = None,
               dataset_fingerprints: dict[str, Any] | None = None) -> ModelBundle:
    """A bundle for freshly trained models, with the robot's joint names and the angle contract filled in;
    `input_ranges`: the operator angles the mapper was trained on (without: inference uses the comfortable
    ranges, app.learning.input_ranges.of_metadata); `dataset_fingerprints`: per dataset of `dataset_hashes`,
    its `dataset_io.fingerprint` (so another machine can tell the same dataset rebuilt there)."""
    desc = get_robot(robot)
    meta = {"format": FORMAT, "version": VERSION, "created": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "robot": robot, "joint_names": list(desc.joint_names), "angle_names": list(ANGLE_NAMES),
            "command_step": COMMAND_STEP, "dataset_hashes": dataset_hashes or {}, "training": training or {},
            "metrics": metrics or {}, "parent": parent}
    if input_ranges is not None:
        meta[RANGES_KEY] = input_ranges.to_metadata()
    if dataset_fingerprints:
        meta["dataset_fingerprints"] = dataset_fingerprints
    bundle = ModelBundle(meta, vae, mapper, baseline)
    bundle.metadata.update(_config_metadata(bundle))
    bundle.metadata["id"] = compute_id(bundle)
    return bundle


def _config_metadata(bundle: ModelBundle) -> dict[str, Any]:
    return {"vae_config": bundle.vae.config.to_dict(),
            "mapper_config": bundle.mapper.config.to_dict() if bundle.mapper is not None else None,
            "baseline_config": bundle.baseline.config.to_dict() if bundle.baseline is not None else None}


def _hashed_configs(bundle: ModelBundle) -> dict[str, Any]:
    """What the id covers besides the tensors: the configs, and the input ranges when the bundle has them (they
    change what the pipeline computes)."""
    configs = _config_metadata(bundle)
    if bundle.metadata.get(RANGES_KEY) is not None:
        configs[RANGES_KEY] = bundle.metadata[RANGES_KEY]
    return configs


def _tensors(bundle: ModelBundle) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    for prefix, module in (("vae", bundle.vae), ("mapper", bundle.mapper), ("baseline", bundle.baseline)):
        if module is not None:
            for k, v in module.state_dict().items():
                out[f"{prefix}.{k}"] = v.detach().to("cpu", torch.float32).contiguous()
    return out


def _hash(tensors: dict[str, torch.Tensor], configs: dict[str, Any]) -> str:
    h = hashlib.sha256(json.dumps(configs, sort_keys=True).encode())
    for name in sorted(tensors):
        a = tensors[name].numpy()
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:12]


def compute_id(bundle: ModelBundle) -> str:
    """Short content hash over the weights and the configs: identical models get the same id."""
    return _hash(_tensors(bundle), _hashed_configs(bundle))


def to_bytes(bundle: ModelBundle) -> bytes:
    """Serialise (the id is recomputed from the content)."""
    from safetensors.torch import save

    bundle.metadata.update(_config_metadata(bundle))
    bundle.metadata["id"] = compute_id(bundle)
    meta = {k: (json.dumps(v) if k in JSON_KEYS else str(v)) for k, v in bundle.metadata.items()}
    return save(_tensors(bundle), metadata=meta)


def save_bundle(bundle: ModelBundle, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write atomically (never half-written; never replaces an existing file unless `overwrite`)."""
    return write_bytes_atomic(Path(path), to_bytes(bundle), overwrite=overwrite)


def load_bundle(path: str | Path, *, expected_robot: str | None = None,
                max_bytes: int = 200_000_000) -> ModelBundle:
    path = Path(path)
    if not path.is_file():
        raise BundleError(f"{path}: no such bundle file")
    size = path.stat().st_size
    if size > max_bytes:
        raise BundleError(f"{path}: {size} bytes, more than the {max_bytes} a bundle may have")
    try:
        return load_bundle_bytes(path.read_bytes(), expected_robot=expected_robot, max_bytes=max_bytes)
    except BundleError as exc:
        raise BundleError(f"{path}: {exc}") from None


def _header(data: bytes) -> dict[str, Any]:
    """The safetensors JSON header. A file that is not one is named by what it looks like (the first byte of a
    valid file can be 0x80 too, so the pickle/zip guess is made only once the length field is invalid)."""
    if len(data) < 10:
        raise BundleError(f"not a safetensors bundle: only {len(data)} bytes")
    (n,) = struct.unpack("<Q", data[:8])
    if n > min(MAX_HEADER, len(data) - 8) or data[8:9] != b"{":
        if data[:2] == b"PK":
            raise BundleError("not a safetensors bundle: it looks like a zip archive (torch.save); bundles are "
                              "never unpickled")
        if data[:1] == b"\x80":
            raise BundleError("not a safetensors bundle: it looks like a Python pickle; bundles are never "
                              "unpickled")
        raise BundleError("not a safetensors bundle: the header length field is invalid")
    try:
        header = json.loads(data[8:8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"not a safetensors bundle: header is not JSON ({exc})") from None
    if not isinstance(header, dict):
        raise BundleError("not a safetensors bundle: header is not a JSON object")
    return header


def _decode_metadata(raw: dict[str, str]) -> dict[str, Any]:
    missing = [k for k in REQUIRED_KEYS if k not in raw]
    if raw.get("format") != FORMAT:
        raise BundleError(f"metadata format is {raw.get('format')!r}, expected {FORMAT!r}")
    if raw.get("version") != VERSION:
        raise BundleError(f"bundle version {raw.get('version')!r}; this code reads version {VERSION!r}")
    if missing:
        raise BundleError(f"metadata lacks {', '.join(missing)}")
    meta: dict[str, Any] = {}
    for k, v in raw.items():
        if k in JSON_KEYS:
            try:
                meta[k] = json.loads(v)
            except json.JSONDecodeError:
                raise BundleError(f"metadata {k!r} is not valid JSON") from None
        else:
            meta[k] = v
    meta.setdefault("parent", "")
    meta.setdefault("command_step", COMMAND_STEP)
    if meta["command_step"] != COMMAND_STEP:
        raise BundleError(f"command_step {meta['command_step']!r}: this code sends decoded step {COMMAND_STEP}")
    if meta.get(RANGES_KEY) is not None:
        try:
            InputRanges.from_metadata(meta[RANGES_KEY])
        except InputRangeError as exc:
            raise BundleError(f"metadata {RANGES_KEY!r}: {exc}") from None
    return meta


def _build(meta: dict[str, Any]) -> tuple[GRUVAE, LatentMapper | None, DirectBaseline | None]:
    def config(key: str, cls: type, from_dict: Any) -> Any:
        d = meta.get(key)
        if d is None:
            return None
        if not isinstance(d, dict):
            raise BundleError(f"metadata {key!r} must be a JSON object, got {type(d).__name__}")
        try:
            c = from_dict(d)
        except (TypeError, ValueError, KeyError) as exc:
            raise BundleError(f"metadata {key!r} does not describe a {cls.__name__}: {exc}") from None
        values = [v for v in c.to_dict().values() if isinstance(v, int | list)]
        flat = [x for v in values for x in (v if isinstance(v, list) else [v])]
        if any(not isinstance(x, int) or isinstance(x, bool) or x <= 0 or x > 4096 for x in flat):
            raise BundleError(f"metadata {key!r} has sizes outside 1..4096: {d}")
        return c

    vc = config("vae_config", VAEConfig, lambda d: VAEConfig(**d))
    mc = config("mapper_config", MapperConfig, MapperConfig.from_dict)
    bc = config("baseline_config", MapperConfig, MapperConfig.from_dict)
    if vc is None:
        raise BundleError("metadata lacks vae_config")
    if mc is not None and (mc.inputs != 2 * len(ANGLE_NAMES) or mc.outputs != vc.latent):
        raise BundleError(f"mapper_config maps {mc.inputs} -> {mc.outputs}; expected {2 * len(ANGLE_NAMES)} -> "
                          f"{vc.latent} (the VAE latent)")
    if bc is not None and (bc.inputs != 2 * len(ANGLE_NAMES) or bc.outputs != vc.features):
        raise BundleError(f"baseline_config maps {bc.inputs} -> {bc.outputs}; expected {2 * len(ANGLE_NAMES)} -> "
                          f"{vc.features}")
    return (GRUVAE(vc), LatentMapper(mc) if mc else None, DirectBaseline(bc) if bc else None)


def _check_robot(meta: dict[str, Any], vae: GRUVAE, expected_robot: str | None) -> None:
    robot = meta["robot"]
    if expected_robot is not None and robot != expected_robot:
        raise BundleError(f"bundle is for robot {robot!r}, expected {expected_robot!r}")
    try:
        desc = get_robot(robot)
    except UnknownRobotError as exc:
        raise BundleError(f"bundle robot: {exc}") from None
    if list(meta["joint_names"]) != list(desc.joint_names):
        raise BundleError(f"joint_names {meta['joint_names']} do not match robot {robot!r}: "
                          f"{list(desc.joint_names)}")
    if vae.config.features != 2 * desc.dof:
        raise BundleError(f"vae_config has {vae.config.features} features; robot {robot!r} needs {2 * desc.dof}")
    if list(meta["angle_names"]) != list(ANGLE_NAMES):
        raise BundleError(f"angle_names {meta['angle_names']} differ from the operator contract "
                          f"{list(ANGLE_NAMES)}")


def load_bundle_bytes(data: bytes, *, expected_robot: str | None = None,
                      max_bytes: int = 20_000_000) -> ModelBundle:
    """Validate and load a bundle from bytes (an upload); raises `BundleError` naming what does not match."""
    from safetensors.torch import load

    if len(data) > max_bytes:
        raise BundleError(f"bundle is {len(data)} bytes, more than the {max_bytes} allowed")
    header = _header(data)
    raw = header.get("__metadata__") or {}
    if not isinstance(raw, dict):
        raise BundleError("safetensors __metadata__ is not an object")
    meta = _decode_metadata(raw)
    vae, mapper, baseline = _build(meta)
    _check_robot(meta, vae, expected_robot)
    try:
        tensors = load(data)
    except Exception as exc:  # safetensors raises its own error types for damaged data
        raise BundleError(f"tensor data unreadable: {exc}") from None
    modules = {"vae": vae, "mapper": mapper, "baseline": baseline}
    expected: dict[str, tuple[int, ...]] = {}
    for prefix, module in modules.items():
        if module is not None:
            expected.update({f"{prefix}.{k}": tuple(v.shape) for k, v in module.state_dict().items()})
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing:
        raise BundleError(f"missing tensor(s): {', '.join(missing[:8])}" + (" ..." if len(missing) > 8 else ""))
    if unexpected:
        raise BundleError(f"unexpected tensor(s) not described by the configs: {', '.join(unexpected[:8])}")
    for name, shape in expected.items():
        t = tensors[name]
        if tuple(t.shape) != shape:
            raise BundleError(f"tensor {name} has shape {list(t.shape)}, the config needs {list(shape)}")
        if t.dtype != torch.float32:
            raise BundleError(f"tensor {name} is {t.dtype}, bundles hold float32")
        if not bool(torch.isfinite(t).all()):
            raise BundleError(f"tensor {name} holds NaN or infinite values")
    for prefix, module in modules.items():
        if module is not None:
            n = len(prefix) + 1
            module.load_state_dict({k[n:]: v for k, v in tensors.items() if k.startswith(prefix + ".")})
            module.eval()
    bundle = ModelBundle(meta, vae, mapper, baseline)
    actual = compute_id(bundle)
    if meta["id"] != actual:
        raise BundleError(f"id {meta['id']!r} does not match the content ({actual!r}): the file was edited or "
                          "is corrupt")
    return bundle


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The decoded metadata of a bundle file without building the models (for listings)."""
    data = Path(path).read_bytes()
    raw = _header(data).get("__metadata__") or {}
    return _decode_metadata(raw)


def numpy_state(module: torch.nn.Module) -> dict[str, np.ndarray]:
    """float64 numpy copies of a module's parameters and buffers (the fast path's input)."""
    return {k: v.detach().cpu().double().numpy().copy() for k, v in module.state_dict().items()}
