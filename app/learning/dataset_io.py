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
