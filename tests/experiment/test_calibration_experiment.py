"""`embody experiment calibration` at a tiny size: a simulated profile-2 person goes through the console's
calibration flow (one take, a short fine-tune job) on a live server, and both bundles are measured on that
person's held-out actions."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from app.cli import main
from app.experiment.calibration import MAX_DEMONSTRATION_S, report, run_calibration, take_set
from app.learning.bundle import load_bundle
from app.learning.operator_dataset import build_operator_dataset, split_actions
from app.learning.studies import person_heldout
from app.learning.training.mapper import method_of
from app.operator.actions import action_trajectory, get_action
from app.teleop.calibration import CALIBRATION_MORE, calibration_actions
from tests.live import require_default_bundle

TAKE = "elbow-flexion-30@forward"
HELD_OUT = ("elbow-flexion-15@low", "multi-joint-08")  # two of the 86's test actions (split seed 0)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_one_take_calibration_runs_the_console_flow_and_measures_both_bundles(tmp_path):
    bundle = require_default_bundle()
    data = build_operator_dataset(profile=2, seed=0, progress=False,
                                  actions=tuple(get_action(a) for a in HELD_OUT + (TAKE,)))
    r = run_calibration(2, bundle, steps=20, actions=(TAKE,), eval_data=data)
    base = load_bundle(bundle)
    assert r["model"] == base.id and r["parent"] == base.id and r["calibrated_model"] != base.id
    # one take of a 3-pose action at 40 Hz pairs: seconds of demonstration, well under the 2 minutes
    assert 40 < r["pairs"] < 40 * 30 and r["demonstration_s"] == pytest.approx(r["pairs"] / 40.0)
    assert r["frames_sent"] > 60 and 0.05 < r["lag_s"] < 1.0
    # the job fine-tunes with the base bundle's own method, as recorded in the new bundle
    assert r["fine_tune_loss"] == asdict(method_of(base.metadata).loss)
    assert set(r["retrain_metrics"]) == {"before", "after"}
    # the held-out frames are the test actions', never the calibration take's
    held = (data.split == 2) & (data.action_id != get_action(TAKE).id)
    assert r["heldout_frames"] == int(held.sum()) > 0
    for key in ("tool_cm_median", "tool_cm_p95", "joint_mae_mean_deg"):
        assert np.isfinite(r["without"][key]) and np.isfinite(r["after"][key])
    assert r["after"] != r["without"]  # the fine-tuned mapper is what was measured
    text = report([r])
    assert f"| 2 | console (1) | {base.id} -> {r['calibrated_model']} |" in text and ("PASS" in text or "MISS" in text)


def test_the_consoles_takes_are_training_actions_inside_two_minutes():
    console, short = take_set("console"), take_set("short")
    assert console == calibration_actions() and short == calibration_actions(short=True) == console[:8]
    assert len(set(console)) == len(console) == len(short) + len(CALIBRATION_MORE) == 20
    assert all(split_actions(0)[get_action(a).id] != 2 for a in console)  # none of the held-out test actions
    assert sum(action_trajectory(get_action(a), 40.0)[0][-1] for a in console) < MAX_DEMONSTRATION_S
    with pytest.raises(ValueError, match="unknown take set"):
        take_set("longer")


def test_person_heldout_leaves_out_the_demonstrated_actions():
    data = build_operator_dataset(profile=3, seed=0, progress=False,
                                  actions=tuple(get_action(a) for a in HELD_OUT))
    zero = {"zeros": lambda a: np.zeros((len(a), 7))}
    both = person_heldout(zero, 3, data=data)["zeros"]
    one = person_heldout(zero, 3, data=data, exclude=(HELD_OUT[1],))["zeros"]
    assert both["frames"] == len(data.q) > one["frames"] == int(np.sum(data.action_id == get_action(HELD_OUT[0]).id))
    with pytest.raises(ValueError, match="no held-out test pairs"):
        person_heldout(zero, 3, data=data, exclude=HELD_OUT)


def test_unknown_profile_or_missing_bundle_is_one_line(tmp_path, capsys):
    assert main(["experiment", "calibration", "--profiles", "9", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    assert main(["experiment", "calibration", "--model", str(tmp_path / "none.safetensors"),
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no bundle at" in err and "\n" not in err and not list(tmp_path.glob("*.json"))


class _Host:
    """Just enough of the service for `Calibration.run`: takes that keep instantly, a retraining that records
    what it was asked for."""

    def __init__(self) -> None:
        self.started: list[dict] = []
        host = self

        class Session:
            async def play(self, action):
                return None

            def keep(self, name, kind):
                return {"file": f"{name}.mcap"}

        class Recordings:
            def unused_name(self, base):
                return base

        class Retraining:
            def start(self, recordings, **kw):
                host.started.append({"recordings": list(recordings), **kw})
                return type("Job", (), {"id": "job1"})()

        self.demonstrations, self.recordings, self.retraining = Session(), Recordings(), Retraining()

    def emit(self, kind, detail=None, **extra):
        pass


def test_the_calibration_flow_weights_its_takes_in_the_fine_tune():
    import asyncio

    from app.teleop.calibration import CALIBRATION_LR, CALIBRATION_RECORDING_FRACTION, Calibration

    host = _Host()
    assert asyncio.run(Calibration(host, "p2", actions=(TAKE,)).run()) == "job1"
    assert host.started == [{"recordings": ["calib-p2-01.mcap"], "kind": "mapper", "steps": None,
                             "recording_fraction": CALIBRATION_RECORDING_FRACTION, "lr": CALIBRATION_LR}]
    assert 0.0 < CALIBRATION_RECORDING_FRACTION <= 1.0
