"""The bundle for the recording and console tests: a copy of the shipped one (tracked, so never missing)."""

from __future__ import annotations

import shutil
from pathlib import Path

from tests.live import require_default_bundle


def ensure_bundle(models_dir: Path) -> Path:
    """`models_dir/default.safetensors`: a copy of the shipped bundle."""
    models_dir.mkdir(parents=True, exist_ok=True)
    dest = models_dir / "default.safetensors"
    if dest.exists():
        return dest
    shutil.copy(require_default_bundle(), dest)
    return dest
