"""The reach experiment's files: written whole, and runs of some participants each merged into one report."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from app.console.targets import TARGETS
from app.experiment.reach import Contact, TrialLog, load_trials, write_outputs


def _run(participant: int, distances: list[float], model: str = "m1", seed: int = 0) -> tuple[dict, dict]:
    logs = []
    for trial, d in enumerate(distances):
        contacts = [Contact(participant, trial, t.name, d < 4.0, 5.0, d + i, 0.9) for i, t in enumerate(TARGETS)]
        logs.append(TrialLog(contacts, 10.0 + trial, model))
    settings = {"participants": str(participant), "trials": len(distances), "pipeline": "vae", "timeout": 25.0,
                "seed": seed, "driver": "sim"}
    return {"vae": logs}, settings


def test_runs_of_single_participants_merge_into_the_report_of_one_run(tmp_path, capsys):
    a, b, whole = tmp_path / "a", tmp_path / "b", tmp_path / "whole"
    run_a, run_b = _run(1, [1.0, 3.0]), _run(2, [5.0, 7.0])
    write_outputs(a, *run_a)
    write_outputs(b, *run_b)
    assert not list(a.glob(".*.part"))  # atomic writes leave no temporary behind
    loaded, settings = load_trials(a / "reach_trials.json")
    assert settings["participants"] == "1" and [log.task_time_s for log in loaded["vae"]] == [10.0, 11.0]

    # the same trials written as one run of both participants
    write_outputs(whole, {"vae": run_a[0]["vae"] + run_b[0]["vae"]}, {**run_a[1], "participants": "1,2"})
    out = tmp_path / "merged"
    assert main(["experiment", "reach", "--merge", str(b), str(a), "--out", str(out)]) == 0
    assert f"wrote {out / 'reach.md'}" in capsys.readouterr().out
    assert (out / "reach.md").read_text() == (whole / "reach.md").read_text()
    assert json.loads((out / "reach.json").read_text()) == json.loads((whole / "reach.json").read_text())
    text = (out / "reach.md").read_text()
    # 6 trials' contacts of distances 1..9: mean (1+2+3 + 3+4+5 + 5+6+7 + 7+8+9) / 12 = 5.0; touched: d < 4
    assert "| all | 10.50±" in text and "5.00±" in text and "(6/12 touched)" in text


@pytest.mark.parametrize(("second", "message"), [
    (_run(2, [1.0, 2.0], seed=1), "runs differ in seed"),
    (_run(1, [1.0, 2.0]), "participant [1] is in more than one run"),
    (_run(2, [1.0, 2.0], model="m2"), "different models"),
])
def test_runs_that_are_not_one_experiment_are_refused_in_one_line(tmp_path, capsys, second, message):
    write_outputs(tmp_path / "a", *_run(1, [1.0, 2.0]))
    write_outputs(tmp_path / "b", *second)
    out = tmp_path / "out"
    assert main(["experiment", "reach", "--merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and not out.exists()


def test_a_folder_without_a_trials_file_is_one_line(tmp_path, capsys):
    assert main(["experiment", "reach", "--merge", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a reach experiment's trials file" in err and len(err.splitlines()) == 1
