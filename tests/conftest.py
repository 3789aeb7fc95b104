"""Shared fixtures: robot descriptions, kinematics, the shared motion-capture data folder; the Hypothesis profile
(`tests/hypothesis_profiles.py`) and the `property` mark on every Hypothesis test."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import is_hypothesis_test

from tests import hypothesis_profiles

os.environ.setdefault("OMP_NUM_THREADS", "1")
hypothesis_profiles.load()

#: The team's shared motion-capture files: `../shared/data/` beside the checkout (`EMBODY_SHARED_DATA` moves it).
SHARED_DATA = Path(os.environ.get("EMBODY_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every Hypothesis test `property` (`pytest -m property` runs them, as the explore profile does)."""
    for item in items:
        if is_hypothesis_test(getattr(item, "obj", None)):
            item.add_marker(pytest.mark.property)


@pytest.fixture(scope="session")
def gen3():
    from app.robots.description import get_robot

    return get_robot("gen3")


@pytest.fixture(scope="session")
def kin(gen3):
    from app.robots.kinematics import Kinematics

    return Kinematics(gen3)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """`../shared/data/` (real motion-capture files, only in the team's checkout): tests that need it skip in a
    user's fresh clone, and fail when `EMBODY_REQUIRE_SHARED_DATA=1` (set by `.ci/run`)."""
    if not SHARED_DATA.is_dir():
        missing = f"{SHARED_DATA} is not there (real motion-capture files are only in the team's checkout)"
        if os.environ.get("EMBODY_REQUIRE_SHARED_DATA") == "1":
            pytest.fail(f"{missing}; EMBODY_REQUIRE_SHARED_DATA=1 requires it")
        pytest.skip(missing)
    return SHARED_DATA


@pytest.fixture
def make_server(tmp_path):
    """Start real servers with custom settings: `with make_server(watchdog_timeout=0.1) as live: ...` (the physics
    arm: `make_server(driver="mujoco")`)."""
    from tests.live import run_server, server_settings

    def start(**overrides):
        return run_server(server_settings(tmp_path, **overrides))

    return start


@pytest.fixture
def live_server(make_server):
    """A real uvicorn server (shipped model, simulated Gen3, no Viser) on a free loopback port:
    `.http_url`, `.operator_url`, `.robot_url`, `.service`."""
    with make_server() as live:
        yield live


@pytest.fixture
def rec_server(tmp_path):
    """A live server (no Viser) whose models folder holds a bundle; `.service`, `.http_url`, `.operator_url`."""
    from tests.live import run_server, server_settings
    from tests.recording.bundles import ensure_bundle

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path)) as live:
        yield live
