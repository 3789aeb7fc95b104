"""Where the project keeps its files: the shipped models, generated data and recordings.

Every path can be moved with an environment variable so that a test, a container or a lab install can keep its
state elsewhere; the defaults are the repository's own folders.
"""

from __future__ import annotations

import os
from pathlib import Path

#: The repository (or install) root: the folder holding `app/`.
ROOT = Path(__file__).resolve().parents[2]


def is_stored_file(path: Path) -> bool:
    """`path.is_file()`, but False for a name no file can have here (longer than the filesystem allows, a NUL
    byte) instead of an OSError or ValueError: ids in URLs are the client's text."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def models_dir() -> Path:
    """Stored model bundles and robot descriptions (`EMBODY_MODELS_DIR`, default `models/`)."""
    return Path(os.environ.get("EMBODY_MODELS_DIR", ROOT / "models"))


def data_dir() -> Path:
    """Generated datasets (`EMBODY_DATA_DIR`, default `data/`, not tracked: regenerate with `embody dataset`)."""
    return Path(os.environ.get("EMBODY_DATA_DIR", ROOT / "data"))


def recordings_dir() -> Path:
    """MCAP recordings made by the console (`EMBODY_RECORDINGS_DIR`, default `recordings/`)."""
    return Path(os.environ.get("EMBODY_RECORDINGS_DIR", ROOT / "recordings"))


def static_dir() -> Path:
    """The plain web page served at `/`."""
    return ROOT / "static"


def shipped_urdf_dir() -> Path:
    """Robot descriptions that ship with the project (never moved by the environment)."""
    return ROOT / "models"
