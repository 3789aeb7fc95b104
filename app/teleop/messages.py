"""The WebSocket messages, defined once (pydantic): bridges, replay clients, the service and tests import these.

`/ws/operator` (one operator drives at a time), client -> server:
    {"type": "frame", "seq": int, "t": float | null, "angles": [12 degrees, app.operator.angles order]}
    {"type": "hello", "takeover": bool, "name": str | null}
server -> client on `/ws/operator`:
    {"type": "error", "seq": int | null, "detail": str}
    {"type": "welcome", ...}, and events such as {"type": "event", "kind": "operator", ...} when taken over.
`/ws/robot` (any number of subscribers), server -> client:
    {"type": "target", "seq", "q", "q_raw", "tool": {"xyz", "quat_wxyz"}, "latency_us", "safety"}
    {"type": "event", "kind": "estop" | "reset" | "watchdog_hold" | "model_switch" | "operator" | ..., ...}
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from app.operator.angles import N_ANGLES, out_of_range


class OperatorFrame(BaseModel):
    """One sample of the operator's right arm."""

    model_config = ConfigDict(extra="forbid", strict=True)  # "1" or true is not a number

    type: Literal["frame"] = "frame"
    seq: int = Field(ge=0, description="sender's sample counter, echoed in targets and errors")
    t: float | None = Field(default=None, description="sender's clock in seconds (optional)")
    angles: list[float] = Field(min_length=N_ANGLES, max_length=N_ANGLES,
                                description="12 angles in degrees, in app.operator.angles.ANGLE_NAMES order")

    @field_validator("angles")
    @classmethod
    def _finite_and_plausible(cls, v: list[float]) -> list[float]:
        for i, a in enumerate(v):
            if not math.isfinite(a):
                raise ValueError(f"angle {i} is not finite ({a})")
        bad = out_of_range(v)  # type: ignore[arg-type]
        if bad:
            raise ValueError("outside the plausible human range: " + "; ".join(bad))
        return v

    @field_validator("t")
    @classmethod
    def _finite_time(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("t is not finite")
        return v


class Hello(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # "1" or true is not a number

    type: Literal["hello"] = "hello"
    takeover: bool = False
    name: str | None = Field(default=None, max_length=100)


class ErrorMessage(BaseModel):
    type: Literal["error"] = "error"
    seq: int | None = None
    detail: str


class ToolPoseMessage(BaseModel):
    xyz: list[float]  # 3, m
    quat_wxyz: list[float]  # 4


class TargetMessage(BaseModel):
    type: Literal["target"] = "target"
    seq: int
    q: list[float]  # 7 rad, as sent after the safety filter
    q_raw: list[float]  # 7 rad, the model's output
    tool: ToolPoseMessage
    latency_us: int  # server time from receipt of the frame to this send
    safety: list[str]  # what the filter did (empty: passed unchanged)


class EventMessage(BaseModel):
    model_config = ConfigDict(extra="allow")

    type: Literal["event"] = "event"
    kind: str
    detail: str | None = None


EVENT_KINDS = ("estop", "reset", "watchdog_hold", "model_switch", "operator", "training", "recording", "source")


def event(kind: str, detail: str | None = None, **extra: Any) -> dict[str, Any]:
    """An event message as a plain dict (ready for json.dumps)."""
    return {"type": "event", "kind": kind, "detail": detail, **extra}
