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
from typing import Any, Final, Literal

import orjson
from pydantic import BaseModel, ConfigDict, Field, field_validator

from app.operator.angles import N_ANGLES, PLAUSIBLE_RANGES_DEG, out_of_range

#: The largest `seq` accepted: targets echo it through orjson, which only encodes 64-bit integers, so a larger one
#: would only fail when the target is sent, after the robot moved.
SEQ_MAX: Final = 2**63 - 1


class OperatorFrame(BaseModel):
    """One sample of the operator's right arm."""

    model_config = ConfigDict(extra="forbid", strict=True)  # "1" or true is not a number

    type: Literal["frame"] = "frame"
    seq: int = Field(ge=0, le=SEQ_MAX, description="sender's sample counter, echoed in targets and errors")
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


# The fast path below reads these as plain floats: no numpy, no attribute look-ups per frame.
_LOW: Final[tuple[float, ...]] = tuple(float(lo) for lo, _ in PLAUSIBLE_RANGES_DEG)
_HIGH: Final[tuple[float, ...]] = tuple(float(hi) for _, hi in PLAUSIBLE_RANGES_DEG)
_isfinite: Final = math.isfinite


def parse_frame_fast(text: str) -> tuple[int, float | None, list[float]] | None:
    """(seq, t, angles) of a frame message that is provably one `OperatorFrame` accepts; None when not proven.

    Why: `json.loads` + `OperatorFrame.model_validate` costs ~130 us per frame when the caches are cold (frames
    arrive every 5 ms), most of it pydantic and its numpy range check. This does the same checks in a handful of
    plain Python comparisons on orjson's output. It only ever says "valid" or "don't know": on None the caller runs
    the normal `json.loads` + pydantic path, which accepts the frame or words the error, so the fast path never
    has to explain a rejection and cannot change which messages are accepted. Every check is at least as strict
    as the contract's (tests/teleop/test_frame_parse.py checks this with hypothesis):

    * orjson rejects what `json.loads` rejects and more (NaN/Infinity literals, overflow to infinity, lone
      surrogates), and like it keeps the last of duplicate keys; an integer literal beyond 64 bits comes back as
      a float (so such a seq is refused here, and such a t is the float pydantic would make of json.loads's int);
    * exact types: `bool` is not a number (strict pydantic agrees); an int is a float field's value (strict
      pydantic accepts it too and converts it, as done here);
    * keys exactly {type, seq, angles} or {type, seq, t, angles} ("type" is required here, not defaulted);
    * `lo <= a <= hi` is false for NaN, so the range test also proves each angle finite.
    """
    try:
        d = orjson.loads(text)
    except Exception:  # malformed, too deep, not UTF-8: let json.loads word the error
        return None
    if type(d) is not dict or d.get("type") != "frame":
        return None
    seq = d.get("seq")
    angles = d.get("angles")
    if type(seq) is not int or not 0 <= seq <= SEQ_MAX or type(angles) is not list or len(angles) != N_ANGLES:
        return None
    n = len(d)
    if n == 4:
        if "t" not in d:  # an unknown key (type, seq and angles are present, as checked above)
            return None
        t = d["t"]
        if t is not None:
            tt = type(t)
            if tt is int:
                t = float(t)  # orjson hands over at most 64-bit ints: always finite as a float
            elif tt is not float or not _isfinite(t):
                return None
    elif n == 3:  # exactly type, seq and angles
        t = None
    else:
        return None
    # In place on orjson's fresh list (ours alone; discarded on None): no second list per frame.
    for i, a in enumerate(angles):
        if type(a) is not float:
            if type(a) is not int:
                return None
            a = angles[i] = float(a)
        if not _LOW[i] <= a <= _HIGH[i]:  # false for NaN too
            return None
    return seq, t, angles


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
