"""The stored model bundles (`models/*.safetensors`) and the active one.

Uploads are validated in full (app.learning.bundle.load_bundle_bytes: no unpickling, every shape checked, the
robot must match) before anything touches the folder, then written atomically under a new name; a stored
bundle is never overwritten. Activation loads and prepares the fast pipeline off the event loop and then swaps
one reference, so a frame is served either by the old model or by the new one, never by a half-loaded one.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.core.atomic import write_bytes_atomic
from app.core.errors import BundleError, EmbodyError
from app.learning.bundle import load_bundle, load_bundle_bytes
from app.learning.fast_inference import FastPipeline


class ModelNotFoundError(EmbodyError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class DuplicateModelError(EmbodyError):
    pass


@dataclass(frozen=True)
class ActiveModel:
    """What the hot path reads, as one reference: swapped whole on activation."""

    id: str
    path: Path
    metadata: dict[str, Any]
    pipeline: Any  # app.learning.fast_inference.FastPipeline: (12,) deg -> (7,) rad


def _summary(path: Path) -> dict[str, Any]:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as fh:
        meta = dict(fh.metadata() or {})
    if meta.get("format") != "embody-bundle":
        raise BundleError(f"{path.name} is not an embody bundle")

    def _json(key: str) -> Any:
        try:
            return json.loads(meta.get(key, "null"))
        except json.JSONDecodeError:
            return meta.get(key)

    return {
        "id": meta.get("id", path.stem),
        "file": path.name,
        "bytes": path.stat().st_size,
        "created": meta.get("created"),
        "robot": meta.get("robot"),
        "parent": meta.get("parent") or None,
        "has_baseline": "baseline_config" in meta and meta.get("baseline_config") not in ("", "null"),
        "metrics": _json("metrics"),
        "training": _json("training"),
    }


class ModelStore:
    def __init__(self, directory: Path, robot: str, max_bytes: int = 20_000_000) -> None:
        self.directory = Path(directory)
        self.robot = robot
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._cache: dict[Path, tuple[float, dict[str, Any]]] = {}

    def list(self) -> list[dict[str, Any]]:
        """Every readable bundle for this robot, newest first (unreadable files are skipped)."""
        out = []
        for path in sorted(self.directory.glob("*.safetensors")):
            try:
                mtime = path.stat().st_mtime
                cached = self._cache.get(path)
                if not cached or cached[0] != mtime:
                    cached = (mtime, _summary(path))
                    self._cache[path] = cached
            except Exception:  # a foreign or damaged file in the folder is not ours to serve
                continue
            if cached[1]["robot"] == self.robot:
                out.append(cached[1])
        return sorted(out, key=lambda s: s.get("created") or "", reverse=True)

    def path_of(self, model_id: str) -> Path:
        for summary in self.list():
            if summary["id"] == model_id:
                return self.directory / summary["file"]
        known = ", ".join(s["id"] for s in self.list()) or "none"
        raise ModelNotFoundError(f"no stored model {model_id!r}; stored: {known}")

    def summary(self, model_id: str) -> dict[str, Any]:
        return _summary(self.path_of(model_id))

    def add_upload(self, data: bytes) -> dict[str, Any]:
        """Validate an uploaded bundle completely, then store it as `<id>.safetensors` (never overwriting)."""
        if len(data) > self.max_bytes:
            raise BundleError(f"upload of {len(data)} bytes exceeds the limit of {self.max_bytes} bytes")
        bundle = load_bundle_bytes(data, expected_robot=self.robot, max_bytes=self.max_bytes)
        with self._lock:
            if any(s["id"] == bundle.id for s in self.list()):
                raise DuplicateModelError(f"model {bundle.id} is already stored")
            path = self.directory / f"{bundle.id}.safetensors"
            write_bytes_atomic(path, data, overwrite=False)
        return _summary(path)

    def prepare(self, model_id: str | None = None, path: Path | None = None, *,
                use_baseline: bool = False) -> ActiveModel:
        """Load a bundle and build its fast pipeline (slow: call off the event loop)."""
        path = Path(path) if path is not None else self.path_of(model_id or "")
        bundle = load_bundle(path, expected_robot=self.robot)
        if use_baseline and bundle.baseline is None:
            raise BundleError(f"{path.name} has no direct baseline network")
        if bundle.mapper is None:
            raise BundleError(f"{path.name} has no mapper: it cannot turn operator angles into targets")
        return ActiveModel(id=bundle.id, path=path, metadata=bundle.metadata,
                           pipeline=FastPipeline(bundle, use_baseline=use_baseline))
