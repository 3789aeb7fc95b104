"""The reach experiment through the real service: participant 1 reaches the three targets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.console.targets import TARGETS, in_area, orientation_similarity, signed_distance
from app.experiment.reach import surface_crossing
from tests.live import DEFAULT_BUNDLE


def test_target_geometry_is_consistent():
    for target in TARGETS:
        assert in_area(target, target.centre)
        assert signed_distance(target, target.centre + 0.01 * target.normal) == pytest.approx(0.01)
        assert orientation_similarity(target, target.pose.rotation) == pytest.approx(1.0)
        assert not in_area(target, target.centre + target.rotation[:, 0] * 0.06)


def test_a_contact_is_judged_where_the_tip_went_through_the_surface():
    target = TARGETS[1]
    x, n = target.rotation[:, 0], target.normal
    # a slanted approach: in front and inside, then one sample later behind the surface and outside the area
    a = target.centre + 0.03 * n + 0.02 * x
    b = target.centre - 0.03 * n + 0.07 * x
    assert in_area(target, a) and not in_area(target, b)
    crossing = surface_crossing(signed_distance(target, a), a, signed_distance(target, b), b)
    assert signed_distance(target, crossing) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(crossing, target.centre + 0.045 * x, atol=1e-12)
    assert in_area(target, crossing)
    # through the surface beside the area: no contact
    c = b + 0.06 * x
    assert not in_area(target, surface_crossing(signed_distance(target, a + 0.06 * x), a + 0.06 * x,
                                                signed_distance(target, c), c))


@pytest.mark.slow
def test_embody_experiment_reach_runs_one_trial_through_the_service_and_writes_its_report(tmp_path, capsys):
    """`embody experiment reach` through its own parser: participant 1, one trial of the VAE pipeline, the
    report and its JSON written. The closed loop runs in wall-clock time, so whether the tip passes through a
    surface within the time allowed depends on the machine's load (a touch came 19 s after its start once, a
    target was missed at 4.3 cm in another run); the closest approach does not, and is asserted for every
    target (seen 1.9-5.3 cm over seeds 0-2; a touch near the area's edge is farther from the centre)."""
    from app.cli import main

    out = tmp_path / "experiment"
    assert main(["experiment", "reach", "--participants", "1", "--trials", "1", "--pipeline", "vae",
                 "--timeout", "30", "--settle", "4", "--seed", "0", "--model", str(DEFAULT_BUNDLE),
                 "--out", str(out)]) == 0
    assert f"wrote {out / 'reach.md'}" in capsys.readouterr().out
    contacts = json.loads((out / "reach.json").read_text())["vae"]
    assert [c["target"] for c in contacts] == [t.name for t in TARGETS]
    assert all(c["participant"] == 1 for c in contacts), contacts
    # A miss's closest approach comes within 6 cm of the centre. A touch passed through the target's square area,
    # anywhere in it: its distance (the tip's, at the first sample behind the surface) is within the area's
    # half-diagonal of the centre, plus the tip's travel in one sample.
    half_size = {t.name: t.half_size for t in TARGETS}
    for c in contacts:
        bound = 100 * math.hypot(half_size[c["target"]], half_size[c["target"]]) + 0.5 if c["touched"] else 6.0
        assert c["distance_cm"] < bound, (bound, c)
    assert any(c["touched"] for c in contacts), contacts
    assert np.median([c["cosine"] for c in contacts]) > 0.8, contacts
    text = (out / "reach.md").read_text()
    assert "embody experiment reach --participants 1 --trials 1 --pipeline vae" in text
    assert "2.73" in text and "| 1 |" in text  # the paper's figure beside participant 1's row
    touched = sum(c["touched"] for c in contacts)
    assert f"({touched}/3 touched)" in text
    mean = np.mean([c["distance_cm"] for c in contacts])
    assert f"{mean:.2f}±" in text
