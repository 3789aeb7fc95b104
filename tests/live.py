"""Real uvicorn servers in-process on free loopback ports, for WebSocket and end-to-end tests."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from app.core.paths import ROOT
from app.embedded import EmbeddedServer as LiveServer  # noqa: F401  (the fixture's type)
from app.embedded import run_server  # noqa: F401

DEFAULT_BUNDLE = Path(os.environ.get("EMBODY_TEST_BUNDLE", ROOT / "models" / "default.safetensors"))


def require_default_bundle() -> Path:
    """The shipped bundle's path; a tracked file, so a missing one is a failure, not a skip."""
    assert DEFAULT_BUNDLE.is_file(), f"{DEFAULT_BUNDLE} is missing: it is tracked (git checkout models/)"
    return DEFAULT_BUNDLE


def server_settings(tmp_path: Path, **overrides: Any) -> Any:
    """Settings for a test server: its own models and recordings folders (the shipped bundle copied in; the
    bundle is tracked, so its absence fails the test)."""
    from app.core.config import Settings

    models = tmp_path / "models"
    models.mkdir(exist_ok=True)
    if not (models / "default.safetensors").exists():
        shutil.copy(require_default_bundle(), models / "default.safetensors")
    recordings = tmp_path / "recordings"
    recordings.mkdir(exist_ok=True)
    # "testserver": the Host that Starlette's TestClient sends (app/api/origin_guard.py answers only own names)
    values = {"port": 0, "viser": False, "models_dir": models, "recordings_dir": recordings,
              "allowed_hosts": "testserver"}
    values.update(overrides)
    return Settings(**values)


def fresh_status(service: Any, timeout: float = 5.0) -> Any:
    """The servo loop's next status after now (its state as the loop holds it, not as the web process last
    assumed): waits for a status of a later tick than the one seen at the call."""
    import time

    seen = service.arm.status.tick if service.arm.status is not None else -1
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = service.arm.status
        if status is not None and status.tick > seen:
            return status
        time.sleep(0.005)
    raise AssertionError(f"no status from the servo loop within {timeout} s")
