"""Hypothesis profiles: `ci`, loaded by default, and `explore` (`HYPOTHESIS_PROFILE=explore pytest -m property`).

`ci` (plain `pytest`, `.ci/run`) draws the same examples on every run (derandomised, no example database), so a
run fails only when the code changed: never because this run happened to draw something new. `explore` draws
fresh random examples, `EXPLORE_SCALE` times as many, and keeps what fails in `.hypothesis/` to replay it first
on the next explore run. Every failure `explore` finds becomes an `@example` on its test, which `ci` then runs
every time (docs/testing.md).

Both profiles leave out Hypothesis's wall-clock checks (the per-example deadline and the too-slow health
check): on a loaded machine those fail on the machine's load, not on the code.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

CI, EXPLORE = "ci", "explore"
#: How many times each property's own `max_examples` the explore profile draws.
EXPLORE_SCALE = 10
#: The environment variable that picks the profile (Hypothesis's pytest option `--hypothesis-profile` works too).
PROFILE_VARIABLE = "HYPOTHESIS_PROFILE"

_NO_WALL_CLOCK = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}

settings.register_profile(CI, derandomize=True, database=None, print_blob=True, **_NO_WALL_CLOCK)
settings.register_profile(EXPLORE, derandomize=False, print_blob=True, **_NO_WALL_CLOCK)


def load() -> str:
    """Load the profile named by `HYPOTHESIS_PROFILE` (default `ci`); an unknown name fails with the known ones."""
    name = os.environ.get(PROFILE_VARIABLE, CI)
    if name not in (CI, EXPLORE):
        raise pytest.UsageError(f"{PROFILE_VARIABLE}={name!r} is not a profile: use {CI!r} (default) or {EXPLORE!r}")
    settings.load_profile(name)
    return name


def examples(n: int) -> int:
    """A property's example budget: `n` under `ci`, `EXPLORE_SCALE * n` under `explore`."""
    return n * EXPLORE_SCALE if settings.get_current_profile_name() == EXPLORE else n
