"""Per-operator calibration: a short guided session of a handful of demonstration actions, then a mapper
fine-tune on them for this person.

The paper trains on one participant and names that as its main limitation; a new operator's arm differs in
gains, offsets and how the shoulder girdle and trunk share a motion (app.operator.profiles). Calibration plays
`calibration_actions()` - one action for each human motion the mapping uses and two multi-joint poses, then
`CALIBRATION_MORE`, under two minutes in all - as demonstration takes, keeps each one as a recording named after
the operator, and starts a mapper fine-tune (app.teleop.retrain) from the active bundle on those recordings plus
the base pairs, with `CALIBRATION_RECORDING_FRACTION` of each batch drawn from the recordings, at `CALIBRATION_LR`.
The new bundle is stored, not activated: the console offers it (or activates it when it is better and the
operator asked for that). The service builds its `Calibrations` (`service.calibration`): one run at a time.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from app.operator.actions import ACTION_NAMES, ACTIONS
from app.recording.recorder import safe_name
from app.teleop.demonstration import DemonstrationSession
from app.teleop.recordings import RecordingManager
from app.teleop.retrain import Retraining

log = logging.getLogger("embody.calibration")

#: The human motions calibration covers (app.operator.actions motion names) and the multi-joint pairs it adds.
CALIBRATION_MOTIONS: Final[tuple[str, ...]] = ("shoulder", "flexion", "rotation", "elbow", "forearm",
                                               "wrist-flexion")
CALIBRATION_MULTI: Final[tuple[str, ...]] = ("multi-joint-01", "multi-joint-02")
#: The share of each fine-tune batch drawn from the calibration takes' pairs (`TrainingSpec.recording_fraction`);
#: the rest are the base pairs, which keep the mapper on the motions the takes do not show (docs/learning.md,
#: "Other people after calibration", measures the choice).
CALIBRATION_RECORDING_FRACTION: Final = 0.5
#: The fine-tune's learning rate (`TrainingSpec.lr`): a few thousand steps on a new person's pairs.
CALIBRATION_LR: Final = 1e-3


#: The takes after the first eight: one more action per motion from the bent pose and six more multi-joint poses
#: (all of the 86's training or validation split, none of its test actions). With them a calibration is twenty
#: takes, 104-110 s of demonstration (inside issue 11's 2 minutes), and ends 0.8-2.6 cm closer than with the first
#: eight alone (docs/learning.md, "The weighted fine-tune").
CALIBRATION_MORE: Final[tuple[str, ...]] = (
    "shoulder-abduction-45@bent", "shoulder-flexion-20@bent", "internal-rotation-36@bent", "elbow-extension-30@bent",
    "pronation-47@bent", "wrist-flexion-48@bent", "multi-joint-03", "multi-joint-04", "multi-joint-05",
    "multi-joint-07", "multi-joint-09", "multi-joint-10")


def calibration_actions(short: bool = False) -> tuple[str, ...]:
    """What the console's calibration plays: one action per motion in `CALIBRATION_MOTIONS` from the 'forward'
    pose (the second of its amplitudes: a clear but comfortable motion) and the multi-joint pairs (eight takes,
    about 40 s; only these when `short`), then `CALIBRATION_MORE`: twenty takes, under two minutes."""
    chosen = []
    for motion in CALIBRATION_MOTIONS:
        names = [a.name for a in ACTIONS if a.motion == motion and a.name.endswith("@forward")]
        if names:
            chosen.append(names[min(1, len(names) - 1)])
    chosen += [n for n in CALIBRATION_MULTI if n in ACTION_NAMES]
    if not short:
        chosen += [n for n in CALIBRATION_MORE if n in ACTION_NAMES]
    return tuple(chosen)


class CalibrationHost(Protocol):
    """What a calibration uses of the service (`TeleopService` is one)."""

    demonstrations: DemonstrationSession
    recordings: RecordingManager
    retraining: Retraining

    def emit(self, kind: str, detail: str | None = None, **extra: Any) -> None: ...


@dataclass
class Calibration:
    """One operator's calibration run. `state`: idle, playing, training, done, failed."""

    service: CalibrationHost
    operator: str
    actions: tuple[str, ...] = field(default_factory=calibration_actions)
    steps: int | None = None  # fine-tune steps (None: the job's default)
    recording_fraction: float | None = CALIBRATION_RECORDING_FRACTION
    lr: float | None = CALIBRATION_LR
    state: str = "idle"
    step: int = 0
    message: str = ""
    recordings: list[str] = field(default_factory=list)
    job_id: str | None = None

    @property
    def session(self) -> DemonstrationSession:
        return self.service.demonstrations

    async def run(self) -> str:
        """Play and keep every action, then start the fine-tune; returns the training job id."""
        name = safe_name(self.operator)
        try:
            for i, action in enumerate(self.actions):
                self.step, self.state = i + 1, "playing"
                self.message = f"calibration {i + 1}/{len(self.actions)}: {action} - mimic the robot"
                await self.session.play(action)
                manager_name = f"calib-{name}-{i + 1:02d}"
                kept = await asyncio.to_thread(self.session.keep, self._unused(manager_name), "calibration")
                self.recordings.append(kept["file"])
            self.state = "training"
            self.message = f"calibration takes recorded ({len(self.recordings)}); fine-tuning the mapper"
            self.job_id = self.service.retraining.start(self.recordings, kind="mapper", steps=self.steps,
                                                        recording_fraction=self.recording_fraction,
                                                        lr=self.lr).id
            self.service.emit("calibration", f"calibration of {self.operator}: fine-tune job {self.job_id} started",
                              job=self.job_id, recordings=self.recordings)
            return self.job_id
        except Exception as exc:
            self.state = "failed"
            self.message = f"calibration failed at step {self.step}: {exc}"
            raise

    def _unused(self, base: str) -> str:
        return self.service.recordings.unused_name(base)


class Calibrations:
    """The service's calibration runs, one at a time; `current` is the latest (the console shows its message)."""

    def __init__(self, service: CalibrationHost) -> None:
        self.service = service
        self.current: Calibration | None = None

    @property
    def running(self) -> bool:
        return self.current is not None and self.current.state in ("playing", "training")

    def begin(self, operator: str, *, actions: tuple[str, ...] | None = None,
              steps: int | None = None) -> Calibration:
        """A new run for `operator` (its `run()` plays it); ValueError while another one runs."""
        if self.running:
            raise ValueError("a calibration is already running")
        run = Calibration(self.service, operator or "operator", steps=steps)
        if actions is not None:
            run.actions = actions
        self.current = run
        return run
