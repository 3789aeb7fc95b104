"""Versioned dataset files: arrays plus JSON metadata in one `.safetensors` file (no pickle anywhere).

Every dataset (robot trajectories, operator pairs) is written with `save_dataset` and read with
`load_dataset`, which checks the format name and version and recomputes the content hash.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load_file, save_file

from app.core.atomic import write_atomic
from app.core.errors import DatasetError


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the arrays' names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


#: Tolerances of `same_dataset` on a fingerprint's statistics: the same generation on another CPU (numpy's and
#: torch's AVX-512 kernels against AVX2 ones) differs in the last bits of its float32 values (relative 1e-7), so
#: its exact hash differs while each statistic moves by far less than these.
FINGERPRINT_RTOL = 1e-5
FINGERPRINT_ATOL = 1e-6
#: Fixed random projections in a float array's fingerprint (each: a standard normal vector seeded by its index,
#: dotted with the flattened array, over the square root of its size).
PROJECTIONS = 4


def fingerprint(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """A platform-independent record of a dataset's content (JSON-able): per array its dtype and shape, and for a
    floating-point array float64 statistics (mean, std, min, max and `PROJECTIONS` fixed random projections), for
    any other its sha256. Two builds match (`same_dataset`) when their integer arrays are equal and their float
    statistics agree to rounding: a change of generation that moves a dataset's values shows, a change in the
    last bits of every value (another CPU's arithmetic) does not."""
    out: dict[str, Any] = {}
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        entry: dict[str, Any] = {"dtype": a.dtype.str, "shape": list(a.shape)}
        if np.issubdtype(a.dtype, np.floating):
            flat = a.astype(np.float64).ravel()
            stats = [flat.mean(), flat.std(), flat.min(), flat.max()] if flat.size else []
            stats += [float(np.random.default_rng(k).standard_normal(flat.size) @ flat) / np.sqrt(flat.size)
                      for k in range(PROJECTIONS)] if flat.size else []
            entry["stats"] = [float(v) for v in stats]
        else:
            entry["sha256"] = hashlib.sha256(a.tobytes()).hexdigest()
        out[name] = entry
    return out


def fingerprint_differences(arrays: dict[str, np.ndarray], recorded: dict[str, Any]) -> list[str]:
    """The arrays (by name) in which `arrays` differ from the `recorded` fingerprint beyond rounding; [] when
    they are the same dataset."""
    now = fingerprint(arrays)
    names = sorted(set(now) | set(recorded))
    differ = []
    for name in names:
        a, b = now.get(name), recorded.get(name)
        if a is None or not isinstance(b, dict) or a["dtype"] != b.get("dtype") or a["shape"] != b.get("shape"):
            differ.append(name)
        elif "stats" in a:
            theirs = b.get("stats")
            if not isinstance(theirs, list) or len(theirs) != len(a["stats"]) or not np.allclose(
                    a["stats"], np.asarray(theirs, dtype=float), rtol=FINGERPRINT_RTOL, atol=FINGERPRINT_ATOL):
                differ.append(name)
        elif a["sha256"] != b.get("sha256"):
            differ.append(name)
    return differ


def same_dataset(arrays: dict[str, np.ndarray], digest: str, recorded: dict[str, Any] | None = None) -> bool:
    """Whether `arrays` are the dataset recorded as `digest` (its `content_hash`) and, when given, `recorded`
    (its `fingerprint`): the same bytes, or, on another machine's arithmetic, the same fingerprint."""
    if content_hash(arrays) == digest:
        return True
    return bool(recorded) and not fingerprint_differences(arrays, recorded or {})


def save_dataset(path: Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any], *,
                 fmt: str, version: int, overwrite: bool = True) -> str:
    """Write atomically; returns the content hash (also stored in the metadata)."""
    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    digest = content_hash(arrays)
    meta = {"format": fmt, "version": str(version), "content_hash": digest, "metadata": json.dumps(metadata)}
    write_atomic(Path(path), lambda tmp: save_file(arrays, str(tmp), metadata=meta), overwrite=overwrite)
    return digest


def read_metadata(path: Path) -> dict[str, str]:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as fh:
        return dict(fh.metadata() or {})


def load_dataset(path: Path, *, fmt: str, version: int) -> tuple[dict[str, np.ndarray], dict[str, Any], str]:
    """(arrays, metadata, content hash); a missing, foreign, old or corrupt file raises `DatasetError`."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path} does not exist; generate it with `embody dataset ...`")
    try:
        header = read_metadata(path)
        arrays = load_file(str(path))
    except Exception as exc:  # safetensors raises several types for a damaged file
        raise DatasetError(f"{path} is not a readable safetensors dataset: {exc}") from exc
    if header.get("format") != fmt:
        raise DatasetError(f"{path} holds format {header.get('format')!r}, expected {fmt!r}")
    if header.get("version") != str(version):
        raise DatasetError(f"{path} is version {header.get('version')}, this code reads version {version}; "
                           "regenerate it")
    digest = content_hash(arrays)
    if digest != header.get("content_hash"):
        raise DatasetError(f"{path}: content hash mismatch (file corrupt or edited)")
    return arrays, json.loads(header.get("metadata", "{}")), digest
