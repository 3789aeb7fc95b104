"""`embody experiment reach`: the paper's target-reaching experiment, in simulation, through the real service.

For each model pipeline (the VAE pipeline, then the direct baseline), a real server is started on a loopback
port with the shipped bundle and the simulated Gen3. Each simulated participant (the four operator profiles)
starts from the fixed start configuration (their arm stretched forward), then reaches the three targets in
order, five trials each, streaming their 12 angles to `/ws/operator` at their sensor's rate and watching the
tool on `/ws/robot` (app.experiment.participant): the measured tool (`tool_measured`), the arm as it is, which on
the physics driver (`--driver mujoco`) lags its command and sags under gravity. A contact is the tool tip passing
through the target surface from the front, inside its area (the simulated person first brings the tip to a point in front of the centre, then
moves in along the normal); at contact we score the Euclidean distance from the target centre (cm) and the cosine similarity of
the tool's approach axis with the surface's inward normal. A target not touched within `timeout_s` counts as a
miss, scored at the closest approach. The table is written beside the paper's figures.

The run's files (`reach.md`, `reach.json`: the contacts per pipeline, `reach_trials.json`: every trial with its
task time, model and the run's settings) are each written atomically. `--merge DIR ...` writes one report from
earlier runs' `reach_trials.json` (e.g. one run per participant, each short enough for a time-boxed session):
the participants' random streams are seeded by (seed, participant, trial), so the merged trials are the ones a
single run with the same settings makes.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from app.console.targets import TARGETS, in_area, orientation_similarity, signed_distance
from app.core.atomic import write_bytes_atomic
from app.core.config import Settings
from app.core.paths import models_dir
from app.embedded import run_server
from app.experiment.participant import SimulatedParticipant
from app.operator.profiles import get_profile
from app.robots.factory import driver_kinds
from app.robots.kinematics import Kinematics

PAPER = {"all_distance_cm": (2.73, 0.95), "all_cosine": (0.98, 0.00),
         "participants": {1: 57.39, 2: 55.96, 3: 186.66, 4: 138.58}}


@dataclass
class Contact:
    participant: int
    trial: int
    target: str
    touched: bool
    time_s: float
    distance_cm: float
    cosine: float


@dataclass
class TrialLog:
    contacts: list[Contact] = field(default_factory=list)
    task_time_s: float = 0.0
    model_id: str | None = None


def surface_crossing(side_a: float, a: np.ndarray, side_b: float, b: np.ndarray) -> np.ndarray:
    """Where the tip's straight path from `a` (signed distance `side_a` > 0, in front) to `b` (`side_b` <= 0)
    passes through the surface plane. The pose is sampled at the participant's rate, so the sample behind the
    surface can lie outside the area even when the tip went through it (a slanted approach); the contact is
    judged where it happened."""
    s = side_a / (side_a - side_b)
    return a + s * (b - a)


async def _trial(op: Any, latest: dict[str, Any], participant: Any, number: int, trial: int,
                 seq0: int, timeout_s: float, settle_s: float) -> tuple[TrialLog, int]:
    rate = participant.profile.rate_hz
    dt = 1.0 / rate
    seq = seq0
    participant.reset()
    log = TrialLog()
    t_settle = time.perf_counter() + settle_s
    while time.perf_counter() < t_settle:  # hold the start pose until the robot is there
        await op.send(json.dumps({"type": "frame", "seq": seq, "angles": participant.start_angles.tolist()}))
        seq += 1
        await asyncio.sleep(dt)
    task_start = time.perf_counter()
    for target in TARGETS:
        participant.new_target()
        start = time.perf_counter()
        best = (math.inf, 0.0)
        touched = False
        next_tick = start
        previous: tuple[float, np.ndarray] | None = None  # (signed distance, tip) at the last sample
        while True:
            now = time.perf_counter()
            if now - start > timeout_s:
                break
            pose = latest.get("pose")
            if pose is not None:
                xyz, rot = pose
                dist = float(np.linalg.norm(xyz - target.centre))
                if dist < best[0]:
                    best = (dist, orientation_similarity(target, rot))
                side = signed_distance(target, xyz)
                # contact: the tip passes through the surface from the front, inside the target area
                if previous is not None and previous[0] > 0.0 >= side \
                        and in_area(target, surface_crossing(previous[0], previous[1], side, xyz)):
                    touched = True
                    best = (dist, orientation_similarity(target, rot))
                    break
                previous = (side, xyz)
            angles = participant.step(now, dt, target)
            await op.send(json.dumps({"type": "frame", "seq": seq, "t": now,
                                      "angles": [round(float(a), 4) for a in angles]}))
            seq += 1
            next_tick += dt
            await asyncio.sleep(max(0.0, next_tick - time.perf_counter()))
        log.contacts.append(Contact(number, trial, target.name, touched, time.perf_counter() - start,
                                    100.0 * best[0], best[1]))
    log.task_time_s = time.perf_counter() - task_start
    return log, seq


async def _run_participants(server: Any, profiles: list[int], trials: int, timeout_s: float, settle_s: float,
                            seed: int) -> list[TrialLog]:
    import websockets

    logs: list[TrialLog] = []
    kin = Kinematics(server.service.description)
    latest: dict[str, Any] = {}
    async with websockets.connect(server.robot_url, max_queue=None) as robot, \
            websockets.connect(server.operator_url) as op:
        await op.recv()  # welcome

        async def watch() -> None:
            async for text in robot:
                msg = json.loads(text)
                if msg.get("type") == "target":
                    tool = msg.get("tool_measured") or msg["tool"]  # the arm as it is, not as commanded
                    xyz = np.array(tool["xyz"])
                    w, x, y, z = tool["quat_wxyz"]
                    rot = pin.Quaternion(w, x, y, z).toRotationMatrix()
                    latest["pose"] = (xyz, rot)
                    if "participant" in latest:
                        latest["participant"].observe(time.perf_counter(), xyz, tool["quat_wxyz"])

        async def drain() -> None:
            async for _ in op:
                pass

        watcher, drainer = asyncio.create_task(watch()), asyncio.create_task(drain())
        seq = 0
        try:
            for number in profiles:
                for trial in range(trials):
                    rng = np.random.default_rng([seed, number, trial])
                    person = SimulatedParticipant(get_profile(number), kin, rng)
                    latest["participant"] = person
                    log, seq = await _trial(op, latest, person, number, trial, seq, timeout_s, settle_s)
                    logs.append(log)
                    print(f"  participant {number} trial {trial + 1}: {log.task_time_s:.1f} s, "
                          + ", ".join(f"{c.distance_cm:.1f} cm{'' if c.touched else ' (miss)'}"
                                      for c in log.contacts), flush=True)
        finally:
            watcher.cancel()
            drainer.cancel()
    return logs


def run_experiment(pipeline: str = "vae", profiles: list[int] | None = None, trials: int = 5,
                   timeout_s: float = 30.0, settle_s: float = 5.0, seed: int = 0,
                   model: Path | None = None, driver: str = "sim") -> list[TrialLog]:
    """Start a server with the given pipeline and driver (sim: kinematic, mujoco: physics) and run every
    participant's trials through it."""
    import tempfile

    profiles = profiles or [1, 2, 3, 4]
    with tempfile.TemporaryDirectory(prefix="embody-reach-") as tmp:
        settings = Settings(port=0, viser=False, pipeline=pipeline, model=model, driver=driver,
                            models_dir=models_dir(), recordings_dir=Path(tmp), watchdog_timeout=1.0)
        with run_server(settings) as server:
            logs = asyncio.run(_run_participants(server, profiles, trials, timeout_s, settle_s, seed))
            for log in logs:
                log.model_id = server.service.active.id if server.service.active else None
            return logs


def _mean_se(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    if len(a) == 0:
        return (math.nan, math.nan)
    se = float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else 0.0
    return float(a.mean()), se


def table(logs: list[TrialLog], title: str) -> str:
    contacts = [c for log in logs for c in log.contacts]
    participants = sorted({c.participant for c in contacts})
    lines = [f"### {title}", "", "| participant | time (s) | " + " | ".join(t.name for t in TARGETS) + " |",
             "|---|---|" + "---|" * len(TARGETS)]
    for p in participants:
        times = [log.task_time_s for log in logs if log.contacts and log.contacts[0].participant == p]
        m, s = _mean_se(times)
        cells = []
        for target in TARGETS:
            cs = [c for c in contacts if c.participant == p and c.target == target.name]
            d, ds = _mean_se([c.distance_cm for c in cs])
            o, os_ = _mean_se([c.cosine for c in cs])
            misses = sum(not c.touched for c in cs)
            cells.append(f"{d:.2f}±{ds:.2f} / {o:.2f}±{os_:.2f}" + (f" ({misses} missed)" if misses else ""))
        lines.append(f"| {p} | {m:.2f}±{s:.2f} | " + " | ".join(cells) + " |")
    d, ds = _mean_se([c.distance_cm for c in contacts])
    o, os_ = _mean_se([c.cosine for c in contacts])
    m, s = _mean_se([log.task_time_s for log in logs])
    touched = sum(c.touched for c in contacts)
    lines.append(f"| all | {m:.2f}±{s:.2f} | {d:.2f}±{ds:.2f} cm / {o:.2f}±{os_:.2f} "
                 f"({touched}/{len(contacts)} touched) |" + " |" * (len(TARGETS) - 1))
    return "\n".join(lines)


def report(results: dict[str, list[TrialLog]], settings: dict[str, Any]) -> str:
    pd, pds = PAPER["all_distance_cm"]
    pc, pcs = PAPER["all_cosine"]
    parts = [
        "# The target-reaching experiment, in simulation",
        "",
        "Command: `embody experiment reach " + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in settings.items())
        + "`. Cells: Euclidean distance at contact (cm) / orientation cosine similarity, mean ± standard error "
        "over trials; time: the whole three-target task.",
        "",
        f"Paper (real participants, real Kinova Gen3): all trials {pd} ± {pds} cm / {pc:.2f} ± {pcs:.2f}; task "
        "times " + ", ".join(f"participant {k}: {v} s" for k, v in PAPER["participants"].items()) + ".",
        "",
    ]
    labels = {"vae": "VAE pipeline (mapper + VAE decoder)", "baseline": "direct baseline network"}
    for pipeline, logs in results.items():
        model = logs[0].model_id if logs else None
        parts += [table(logs, f"{labels.get(pipeline, pipeline)}, model {model}"), ""]
    parts.append("Simulated participants are app.operator.profiles 1-4 closing the loop on the tool pose they see "
                 "(app/experiment/participant.py); profile 1's recordings trained the model.")
    return "\n".join(parts) + "\n"


TRIALS_FILE = "reach_trials.json"


def trials_json(results: dict[str, list[TrialLog]], settings: dict[str, Any]) -> dict[str, Any]:
    """The run's trials, as `reach_trials.json` holds them."""
    return {"settings": settings, "pipelines": {k: [asdict(log) for log in v] for k, v in results.items()}}


def load_trials(path: Path) -> tuple[dict[str, list[TrialLog]], dict[str, Any]]:
    """One run's `reach_trials.json` -> (trials per pipeline, settings). Raises ValueError on a file that is
    not one."""
    try:
        doc = json.loads(path.read_text())
        results = {k: [TrialLog([Contact(**c) for c in log["contacts"]], float(log["task_time_s"]),
                                log.get("model_id")) for log in logs]
                   for k, logs in doc["pipelines"].items()}
        return results, dict(doc["settings"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a reach experiment's trials file ({exc})") from exc


def merge_runs(runs: list[tuple[dict[str, list[TrialLog]], dict[str, Any]]]) -> tuple[
        dict[str, list[TrialLog]], dict[str, Any]]:
    """Combine runs made with the same settings (participants aside): trials per pipeline in participant and
    trial order, the participants joined. A run that repeats a participant of another, or differs in trials,
    timeout, seed, driver or model, is refused (ValueError): its trials would not be one experiment's."""
    merged: dict[str, list[TrialLog]] = {}
    keys = ("trials", "timeout", "seed", "driver")
    first = runs[0][1]
    seen: dict[str, set[int]] = {}
    for results, settings in runs:
        for key in keys:
            if settings.get(key) != first.get(key):
                raise ValueError(f"runs differ in {key}: {first.get(key)!r} and {settings.get(key)!r}")
        for pipeline, logs in results.items():
            for log in logs:
                if any(other.model_id != log.model_id for other in merged.get(pipeline, [])[:1]):
                    raise ValueError(f"{pipeline}: runs used different models "
                                     f"({merged[pipeline][0].model_id} and {log.model_id})")
                merged.setdefault(pipeline, []).append(log)
            ps = {log.contacts[0].participant for log in logs if log.contacts}
            if seen.setdefault(pipeline, set()) & ps:
                raise ValueError(f"{pipeline}: participant {sorted(seen[pipeline] & ps)} is in more than one run")
            seen[pipeline] |= ps
    for logs in merged.values():
        logs.sort(key=lambda log: (log.contacts[0].participant, log.contacts[0].trial) if log.contacts else (0, 0))
    participants = sorted(set().union(*seen.values())) if seen else []
    pipelines = [k for k in ("vae", "baseline") if k in merged] + [k for k in merged if k not in ("vae", "baseline")]
    settings = {"participants": ",".join(map(str, participants)), "trials": first.get("trials"),
                "pipeline": "both" if len(pipelines) == 2 else pipelines[0], "timeout": first.get("timeout"),
                "seed": first.get("seed"), "driver": first.get("driver")}
    return {k: merged[k] for k in pipelines}, settings


def write_outputs(out: Path, results: dict[str, list[TrialLog]], settings: dict[str, Any]) -> str:
    """The report, the contacts and the trials, each file written atomically (replacing an earlier run's)."""
    text = report(results, settings)
    contacts = {k: [asdict(c) for log in v for c in log.contacts] for k, v in results.items()}
    write_bytes_atomic(out / "reach_trials.json", json.dumps(trials_json(results, settings), indent=1).encode(),
                       overwrite=True)
    write_bytes_atomic(out / "reach.json", json.dumps(contacts, indent=1).encode(), overwrite=True)
    write_bytes_atomic(out / "reach.md", text.encode(), overwrite=True)
    return text


def cli_main(args: Any) -> int:
    out = Path(args.out)
    if args.merge:
        try:
            results, settings = merge_runs([load_trials(Path(d) / TRIALS_FILE) for d in args.merge])
        except ValueError as exc:
            print(f"embody experiment reach --merge: {exc}", file=sys.stderr)
            return 2
        text = write_outputs(out, results, settings)
        print(text)
        print(f"wrote {out / 'reach.md'}")
        return 0
    numbers = args.participants.split(",")
    for number in numbers:  # an unknown one is refused before any server starts
        get_profile(number)
    profiles = [int(p) for p in numbers]
    pipelines = ["vae", "baseline"] if args.pipeline == "both" else [args.pipeline]
    results = {}
    if args.driver not in driver_kinds():
        print(f"embody experiment reach: unknown driver {args.driver!r}; kinds: {', '.join(driver_kinds())}",
              file=sys.stderr)
        return 2
    for pipeline in pipelines:
        print(f"== {pipeline} pipeline, {args.driver} driver", flush=True)
        results[pipeline] = run_experiment(pipeline, profiles, args.trials, args.timeout, args.settle, args.seed,
                                           Path(args.model) if args.model else None, args.driver)
    settings = {"participants": args.participants, "trials": args.trials, "pipeline": args.pipeline,
                "timeout": args.timeout, "seed": args.seed, "driver": args.driver}
    text = write_outputs(out, results, settings)
    print(text)
    print(f"wrote {out / 'reach.md'}")
    return 0
