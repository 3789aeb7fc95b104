"""`embody experiment calibration`: another person after the console's calibration flow, measured.

For each operator profile asked for, a real server is started on a loopback port with a copy of the bundle (in
a temporary models folder, where the fine-tune's new bundle lands). A simulated person of that profile
(app.experiment.demonstrator) mimics the robot while `app.teleop.calibration.Calibration` runs exactly as the
console's "calibrate" button runs it: its demonstration takes are played, kept as calibration recordings and a
mapper fine-tune job (app.learning.jobs, through app.teleop.retrain) starts on them plus the base pairs. When
the job has finished, the base bundle and the calibrated one are measured on that profile's held-out actions
(app.learning.studies.person_heldout: the 86 actions' test split as the profile mimics it, less the calibration
actions) through `FastPipeline`, as served.

`--takes console` plays the console's own takes (`calibration_actions()`: twenty, under the 2 minutes of
demonstration issue 11 allows), `--takes short` their first eight. Each profile's result is written
(atomically) as `calibration-profile<N>.json` in the output folder, and
`calibration.md` is rendered from every such file there, so profiles run one command at a time add up to one
report.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Final

import numpy as np

from app.core.atomic import write_bytes_atomic
from app.core.config import Settings
from app.core.paths import models_dir
from app.embedded import run_server
from app.experiment.demonstrator import LiveMimic
from app.learning.bundle import load_bundle
from app.learning.fast_inference import FastPipeline
from app.learning.pairs import load_pairs_from_recordings
from app.learning.studies import PAIR_RATE_HZ, person_heldout
from app.operator.profiles import get_profile
from app.teleop.calibration import Calibration, calibration_actions

TARGET_TOOL_MEDIAN_CM: Final = 3.0  # issue 11: another person after calibration
MAX_DEMONSTRATION_S: Final = 120.0  # issue 11: at most 2 minutes of demonstration
FIGURES: Final = ("tool_cm_median", "tool_cm_p95", "joint_mae_mean_deg", "cos_mean")
TAKE_SETS: Final = ("console", "short")


def take_set(name: str) -> tuple[str, ...]:
    """The calibration's actions: "console" (what the console's button plays: twenty takes) or "short" (its
    first eight, the console's earlier and shorter set)."""
    if name not in TAKE_SETS:
        raise ValueError(f"unknown take set {name!r}; sets: {', '.join(TAKE_SETS)}")
    return calibration_actions(short=name == "short")


def run_calibration(profile: int, model: Path, *, steps: int | None = None, actions: tuple[str, ...] | None = None,
                    seed: int = 0, job_timeout_s: float = 900.0, eval_data: Any = None) -> dict[str, Any]:
    """Calibrate `profile` from bundle `model` through a live service; the result (see the module) as a dict."""
    prof = get_profile(profile)
    chosen = tuple(actions) if actions is not None else calibration_actions()
    with tempfile.TemporaryDirectory(prefix="embody-calibration-") as tmp:
        models = Path(tmp) / "models"
        models.mkdir()
        base_path = models / Path(model).name
        shutil.copyfile(model, base_path)
        settings = Settings(port=0, viser=False, pipeline="vae", model=base_path, models_dir=models,
                            recordings_dir=Path(tmp) / "recordings", watchdog_timeout=1.0)
        rng = np.random.default_rng([seed, profile])
        with run_server(settings) as server:
            service = server.service
            calib = Calibration(service, f"profile{profile}", actions=chosen, steps=steps)
            start = time.monotonic()
            with LiveMimic(server, prof, rng) as person:
                job_id = asyncio.run_coroutine_threadsafe(calib.run(), service.loop).result(timeout=600)
            takes_s = time.monotonic() - start
            job = service.training.get(job_id)
            load_start = os.getloadavg()[0]
            deadline = time.monotonic() + job_timeout_s
            while job.state in ("queued", "running") and time.monotonic() < deadline:
                time.sleep(0.5)
            if job.state != "succeeded":
                raise RuntimeError(f"profile {profile}: calibration fine-tune job {job_id} {job.state}: {job.error}")
            recordings = [service.settings.recordings_dir / f for f in calib.recordings]
            angles, _ = load_pairs_from_recordings(recordings)
            base, calibrated = load_bundle(base_path), load_bundle(Path(job.bundle_path))
            load_end = os.getloadavg()[0]
            fine_tune_s = float((job.finished or time.time()) - job.created)
            retrain = (job.metrics or {}).get("retrain", {})
            job_training = calibrated.metadata.get("training") or {}
            mapper_info = job_training.get("mapper", {})
        errors = person_heldout({"without": FastPipeline(base).batch, "after": FastPipeline(calibrated).batch},
                                profile, seed=seed, exclude=chosen, data=eval_data)
    return {
        "profile": profile, "model": base.id, "calibrated_model": calibrated.id,
        "parent": calibrated.metadata.get("parent"),
        "actions": list(chosen), "pairs": int(len(angles)), "demonstration_s": len(angles) / PAIR_RATE_HZ,
        "takes_wall_s": takes_s, "frames_sent": person.sent, "lag_s": person.lag_s,
        "fine_tune_steps": steps, "fine_tune_wall_s": fine_tune_s, "fine_tune_loss": mapper_info.get("loss"),
        "fine_tune_cpu_s": job_training.get("cpu_s"), "fine_tune_load": [round(load_start, 2), round(load_end, 2)],
        "recording_fraction": (job_training.get("job") or {}).get("recording_fraction"),
        "base_pairs_hash": (calibrated.metadata.get("dataset_hashes") or {}).get("operator_profile1"),
        "retrain_metrics": retrain, "seed": seed,
        "without": {k: errors["without"][k] for k in FIGURES}, "after": {k: errors["after"][k] for k in FIGURES},
        "heldout_frames": errors["after"]["frames"],
    }


def result_path(out: Path, profile: int) -> Path:
    return out / f"calibration-profile{profile}.json"


def _fine_tune_time(r: dict[str, Any]) -> str:
    """"wall / CPU at load a-b" (the 1-minute load average when the job was waited for and when it ended); a
    result of an older run has the wall time alone."""
    text = f"{r['fine_tune_wall_s']:.0f}"
    if r.get("fine_tune_cpu_s") is not None:
        text += f" / {r['fine_tune_cpu_s']:.0f}"
    if r.get("fine_tune_load"):
        text += " at {:.1f}-{:.1f}".format(*r["fine_tune_load"])
    return text


def report(results: list[dict[str, Any]]) -> str:
    """Markdown: per profile, the held-out figures without and after calibration, with the target."""
    lines = ["# Another person after the console's calibration flow", "",
             f"Target (issue 11): held-out tool median <= {TARGET_TOOL_MEDIAN_CM:g} cm after at most "
             f"{MAX_DEMONSTRATION_S / 60:g} minutes of demonstration.", "",
             "| profile | takes | model -> calibrated | demonstration (s) | fine-tune wall / CPU (s) at load | "
             "held-out frames | "
             "tool median without / after (cm) | tool p95 without / after (cm) | joint MAE without / after (deg) | "
             "cosine without / after | target |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: r["profile"]):
        w, a = r["without"], r["after"]
        ok = a["tool_cm_median"] <= TARGET_TOOL_MEDIAN_CM and r["demonstration_s"] <= MAX_DEMONSTRATION_S
        margin = TARGET_TOOL_MEDIAN_CM - a["tool_cm_median"]
        verdict = f"{'PASS' if ok else 'MISS'} ({abs(margin):.2f} cm {'under' if margin >= 0 else 'over'})"
        lines.append(
            f"| {r['profile']} | {r.get('takes', 'console')} ({len(r['actions'])}) | {r['model']} -> "
            f"{r['calibrated_model']} | {r['demonstration_s']:.1f} | "
            f"{_fine_tune_time(r)} | {r['heldout_frames']} | {w['tool_cm_median']:.2f} / "
            f"{a['tool_cm_median']:.2f} | {w['tool_cm_p95']:.2f} / {a['tool_cm_p95']:.2f} | "
            f"{w['joint_mae_mean_deg']:.2f} / {a['joint_mae_mean_deg']:.2f} | {w['cos_mean']:.3f} / "
            f"{a['cos_mean']:.3f} | {verdict} |")
    if results:
        r0 = results[0]
        lines += ["", f"Calibration actions (the longest set): {', '.join(max((r['actions'] for r in results), key=len))}; fine-tune steps: "
                  f"{r0['fine_tune_steps'] or 'the job default'}; share of each batch from the takes: "
                  f"{r0.get('recording_fraction') or 'in proportion'}; fine-tune loss: {r0['fine_tune_loss']}; base pairs "
                  f"(data/operator_profile1.safetensors) {r0['base_pairs_hash']}. Demonstration: the calibration "
                  "recordings' pairs at 40 Hz; fine-tune: from the job's creation to its end (wall) and the CPU time "
                  "of its run in the spawned job process (the process start and imports not counted), on this machine."]
    return "\n".join(lines) + "\n"


def cli_main(args: Any) -> int:
    try:
        profiles = [get_profile(p).number for p in args.profiles.split(",")]
    except Exception as exc:  # noqa: BLE001 - an unknown profile is the user's mistake: one line
        print(f"embody experiment calibration: {exc}", file=sys.stderr)
        return 2
    model = Path(args.model) if args.model else models_dir() / "default.safetensors"
    if not model.is_file():
        print(f"embody experiment calibration: no bundle at {model} (`embody train default` makes it)",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    actions = take_set(args.takes)
    for profile in profiles:
        print(f"== profile {profile}: calibration takes ({args.takes}), then the fine-tune", flush=True)
        result = run_calibration(profile, model, steps=args.steps, seed=args.seed, actions=actions)
        result["takes"] = args.takes
        write_bytes_atomic(result_path(out, profile), json.dumps(result, indent=1).encode(), overwrite=True)
        print(f"  profile {profile}: {result['demonstration_s']:.1f} s of demonstration, held-out tool median "
              f"{result['without']['tool_cm_median']:.2f} cm without -> {result['after']['tool_cm_median']:.2f} cm "
              f"after (fine-tune {result['fine_tune_wall_s']:.0f} s)", flush=True)
    results = [json.loads(p.read_text()) for p in sorted(out.glob("calibration-profile*.json"))]
    text = report(results)
    write_bytes_atomic(out / "calibration.md", text.encode(), overwrite=True)
    print(text)
    print(f"wrote {out / 'calibration.md'}")
    return 0
