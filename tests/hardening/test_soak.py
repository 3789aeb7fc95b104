"""The soak in short (bench/bench_soak.py, scaled): 75 s at 200 Hz through five fault cycles and two retrains, each
activated and rolled back: one in the warm-up cycle, one after the warm sample, so a retrain that leaves
descriptors or memory behind fails the leak checks; no target lost, memory bounded, recordings complete."""

from __future__ import annotations

import pytest

from bench.bench_soak import MAX_RSS_GROWTH_MB, SoakConfig, passed, report, soak


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_short_soak_loses_nothing_and_leaks_nothing():
    result = soak(SoakConfig(duration_s=75, block_s=15, cycle_s=15, retrain_every_s=40, retrain_steps=100))
    print(report(result, "tests/hardening/test_soak.py"))
    met = passed(result)
    assert result.errors == []
    assert result.lost == 0, (result.lost, result.sent)
    assert result.sent >= 0.5 * 75 * 200  # it streamed (below 200 Hz only when this machine is busy)
    assert met["every bad frame answered"] and result.bad_sent == 5 * 4
    assert result.events == {"bad_frames": 5, "estop_reset": 5, "reconnect": 5, "recording": 5, "retrain": 2,
                             "subscribers_join": 5, "subscribers_vanish": 5, "takeover": 5}
    warm = result.samples["warm"]
    assert sorted(x["start_s"] > warm.t for x in result.retrains) == [False, True], (warm, result.retrains)
    assert met["no file descriptor leak"], (warm, result.samples["end"])
    assert result.rss_growth_mb < MAX_RSS_GROWTH_MB, result.samples
    assert met["recordings complete, readable, no gap"], result.recordings
    assert all(r["tf"] > 0 and r["frames"] > 0 for r in result.recordings)
    assert met["retrains activated and rolled back"], result.retrains
    assert met["no subscriber left behind"], result.subscribers_end
