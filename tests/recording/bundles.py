"""A bundle for the recording and console tests: the shipped one when it is there, else a small untrained one.

The recording tests check plumbing (files, channels, replay), not model quality, so an untrained but valid bundle
(seeded, deterministic) lets them run in a fresh checkout before the default model is trained.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from tests.live import DEFAULT_BUNDLE


def ensure_bundle(models_dir: Path) -> Path:
    """`models_dir/default.safetensors`: a copy of the shipped bundle, or a seeded untrained one."""
    models_dir.mkdir(parents=True, exist_ok=True)
    dest = models_dir / "default.safetensors"
    if dest.exists():
        return dest
    if DEFAULT_BUNDLE.exists():
        shutil.copy(DEFAULT_BUNDLE, dest)
        return dest
    import torch

    from app.learning.bundle import new_bundle, save_bundle
    from app.learning.mapper import LatentMapper, MapperConfig
    from app.learning.vae import GRUVAE, VAEConfig

    torch.manual_seed(0)
    vae = GRUVAE(VAEConfig()).eval()
    mapper = LatentMapper(MapperConfig()).eval()
    save_bundle(new_bundle(vae, mapper, metrics={"note": "untrained test bundle"}), dest)
    return dest
