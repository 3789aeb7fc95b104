"""The WebSocket messages, defined once (pydantic): the service, bridges, replay clients and tests import these,
and the MCAP channel schemas (app.recording.schemas) and the OpenAPI document's components are generated from them.

`/ws/operator` (one operator drives at a time), client -> server:
    `OperatorFrame` {"type": "frame", "seq": int, "t": float | null, "angles": [12 degrees, ANGLE_NAMES order]}
    `Hello`         {"type": "hello", "takeover": bool, "name": str | null}
    {"type": "ping", "seq": int}, answered with `Pong`
server -> client on `/ws/operator`:
    `ErrorMessage`  {"type": "error", "seq": int | null, "detail": str}
    `Welcome`       {"type": "welcome", "active": true, ...}, and `EventMessage`s such as
                    {"type": "event", "kind": "operator", ...} when taken over
`/ws/robot` (any number of subscribers), server -> client:
    `TargetMessage` {"type": "target", "seq", "q", "q_raw", "tool": {"xyz", "quat_wxyz"}, "latency_us", "safety", "out_of_range"}
    `EventMessage`  {"type": "event", "kind": "estop" | "reset" | "watchdog_hold" | "model_switch" | ..., ...}
`/ws/status` (the operator page's status, pushed), server -> client:
    `StatusMessage` {"type": "status", "t", "health", "models", "recordings", "training"} (a list left null: unchanged)
client -> server on `/ws/status`:
    `Refresh`       {"type": "refresh"}: send a whole status now

Each message serialises with `to_json` (the fields that were set, `type` always): a field is sent only by the
sender that fills it, as `Welcome` shows.
"""

from __future__ import annotations

import math
from typing import Any, Final, Literal

import orjson
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from app.operator.angles import ANGLE_NAMES, N_ANGLES, PLAUSIBLE_RANGES_DEG, out_of_range

#: The largest `seq` accepted: targets echo it through orjson, which only encodes 64-bit integers, so a larger one
#: would only fail when the target is sent, after the robot moved.
SEQ_MAX: Final = 2**63 - 1
#: The close code of `/ws/operator` for "another operator took over": a client does not reconnect after it.
CLOSE_TAKEN_OVER: Final = 4001
#: The close code of both sockets for a missing or wrong API token.
CLOSE_POLICY: Final = 1008


def validation_detail(exc: ValidationError, what: str = "message") -> str:
    """Why a message was refused, in one line: `field: reason` for the first three problems (`what` names a
    problem of the whole message)."""
    parts = []
    for err in exc.errors()[:3]:
        where = ".".join(str(p) for p in err.get("loc", ())) or what
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)


class Message(BaseModel):
    """A message on the wire: `type` counts as set, so `to_json` always writes it."""

    def model_post_init(self, context: Any, /) -> None:
        self.__pydantic_fields_set__.add("type")

    def to_json(self) -> str:
        return self.model_dump_json(exclude_unset=True)


class OperatorFrame(Message):
    """One sample of the operator's right arm."""

    model_config = ConfigDict(extra="forbid", strict=True)  # "1" or true is not a number

    type: Literal["frame"] = "frame"
    seq: int = Field(ge=0, le=SEQ_MAX, description="sender's sample counter, echoed in targets and errors")
    t: float | None = Field(default=None, description="sender's clock in seconds (optional)")
    angles: list[float] = Field(min_length=N_ANGLES, max_length=N_ANGLES,
                                description="deg, in this order: " + ", ".join(ANGLE_NAMES))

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

    Why: `json.loads` + `OperatorFrame.model_validate` is the slowest stage of a cold frame in the web process,
    most of it pydantic and its numpy range check. This does the same checks in a handful of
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


class Hello(Message):
    model_config = ConfigDict(extra="forbid", strict=True)  # "1" or true is not a number

    type: Literal["hello"] = "hello"
    takeover: bool = Field(default=False, description="take the robot from the operator driving it")
    name: str | None = Field(default=None, max_length=100, description="shown in the console and in events")


class Welcome(Message):
    """This client is the active operator. Sent on connect (with `model` and `angle_order`), after a `hello` of
    the active operator, and after a takeover (with `took_over`)."""

    type: Literal["welcome"] = "welcome"
    active: bool = True

    def model_post_init(self, context: Any, /) -> None:
        self.__pydantic_fields_set__.update(("type", "active"))
    model: str | None = Field(default=None, description="the active model's id (null: none, frames are refused)")
    angle_order: str | None = Field(default=None, description="where the order of the 12 angles is defined")
    took_over: str | None = Field(default=None, description="the operator this client took the robot from")


class ErrorMessage(Message):
    type: Literal["error"] = "error"
    seq: int | None = Field(default=None, description="the refused message's seq, when it had one")
    detail: str


class Pong(Message):
    type: Literal["pong"] = "pong"
    seq: int | None = Field(default=None, description="the ping's seq")
    t: float = Field(description="server wall clock, s")


class ToolPoseMessage(BaseModel):
    model_config = ConfigDict(extra="forbid")

    xyz: list[float] = Field(min_length=3, max_length=3, description="m, in the robot base frame")
    quat_wxyz: list[float] = Field(min_length=4, max_length=4, description="unit quaternion w, x, y, z")


class ContactMessage(BaseModel):
    """A link of the arm touching its work cell (drivers that sense contact: the physics arm)."""

    model_config = ConfigDict(extra="forbid")

    link: str = Field(description="the arm's link")
    other: str = Field(description="what it touches, e.g. table")
    position: list[float] = Field(min_length=3, max_length=3, description="m, in the robot base frame")
    depth: float = Field(description="m, how far the two interpenetrate")
    force: float = Field(description="N, the normal force")


# The servo loop (app/servo/loop.py) builds the target as a dict with these keys and sends it with orjson, for
# speed; tests/wire/test_messages.py validates every target it emits against this model, which forbids other keys.
# A new field is one line here, with a default (so earlier recordings stay valid), and one where the service
# computes it; the MCAP channel schema and the OpenAPI document follow from this class.
class TargetMessage(Message):
    """One joint target sent to the robot, after the safety filter."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["target"] = "target"
    seq: int = Field(description="the frame's seq (-1: a command from the console, see `source`)")
    q: list[float] = Field(description="rad, as sent after the safety filter")
    q_raw: list[float] = Field(description="rad, the model's output")
    tool: ToolPoseMessage = Field(description="tool pose of the sent configuration")
    latency_us: int = Field(description="server time from receipt of the frame to this send, us")
    safety: list[str] = Field(description="what the safety filter did (empty: passed unchanged)")
    source: str | None = Field(default=None, description="set when the target did not come from a frame")
    out_of_range: dict[str, float] = Field(
        default_factory=dict,
        description="{angle name: signed degrees beyond the range the active model was trained on} for each "
                    "operator angle clamped to that range before the mapper (> 0 above its high end, < 0 below "
                    "its low end); {} when every angle is inside and for the console's own commands")
    # The arm as the driver measured it when this target was sent (the physics arm lags and sags; the kinematic
    # one lags only its velocity and acceleration limits).
    q_measured: list[float] | None = Field(default=None, description="rad, measured joint positions")
    dq_measured: list[float] | None = Field(default=None, description="rad/s, measured joint velocities")
    tau: list[float] | None = Field(default=None, description="N m, applied joint torques (null: a driver "
                                    "without dynamics)")
    tool_measured: ToolPoseMessage | None = Field(default=None, description="tool pose of the measured joints")
    contacts: list[ContactMessage] | None = Field(default=None, description="the arm's contacts with its work "
                                                  "cell (null: a driver that senses none)")
    # The servo loop's tick that sent it (the loop commands the arm at a fixed rate: app/servo/loop.py)
    tick: int | None = Field(default=None, description="the servo loop's tick counter when this target was sent")
    late_us: int | None = Field(default=None, description="how late that tick ran against its due time, us")
    superseded: list[int] | None = Field(default=None, description="the seqs of frames that arrived in the same "
                                         "tick before this one: a newer frame replaced them, none was mapped")


class EventMessage(Message):
    """Something happened: `kind` says what (`EVENT_KINDS`), `detail` in words; kinds add fields of their own."""

    model_config = ConfigDict(extra="allow")

    type: Literal["event"] = "event"
    kind: str
    detail: str | None = None
    t: float | None = Field(default=None, description="server wall clock, s")


class StatusMessage(Message):
    """`/ws/status`: what the operator page shows, pushed every `interval_s` instead of four polls. `health` is
    what `GET /api/health` answers; each list is what its route answers (`GET /api/models`, `/api/recordings`,
    `/api/training`), sent in the socket's first message, after a `Refresh` and whenever it changed since the
    socket's last message, and null otherwise."""

    type: Literal["status"] = "status"
    t: float = Field(description="server wall clock, s")
    health: dict[str, Any] = Field(description="GET /api/health's answer")
    models: list[dict[str, Any]] | None = Field(default=None, description="GET /api/models's answer (null: "
                                                "unchanged since this socket's last status)")
    recordings: list[dict[str, Any]] | None = Field(default=None, description="GET /api/recordings's answer "
                                                    "(null: unchanged)")
    training: list[dict[str, Any]] | None = Field(default=None, description="GET /api/training's answer (null: "
                                                  "unchanged)")


class Refresh(Message):
    """`/ws/status`, client -> server: send a whole `StatusMessage` now (every list in it), as after an action."""

    model_config = ConfigDict(extra="forbid", strict=True)

    type: Literal["refresh"] = "refresh"


#: Every message of the contract, by its `type`.
MESSAGES: Final[dict[str, type[Message]]] = {
    m.model_fields["type"].default: m
    for m in (OperatorFrame, Hello, Welcome, ErrorMessage, Pong, TargetMessage, EventMessage, StatusMessage,
              Refresh)}
#: The keys of a target message, in order: what the servo loop's dict holds.
TARGET_KEYS: Final = tuple(TargetMessage.model_fields)


EVENT_KINDS = ("estop", "reset", "watchdog_hold", "model_switch", "operator", "training", "recording", "source",
               "collision_slowdown", "collision_stop", "singularity_slowdown", "singularity_stop", "scene",
               "servo_down", "servo_up", "driver_link_up", "driver_stale", "driver_state_back", "driver_following_error",
               "driver_link_error", "driver_bad_state")


def event(kind: str, detail: str | None = None, **extra: Any) -> dict[str, Any]:
    """An `EventMessage` as a plain dict (ready for json.dumps; the console and recorders keep it as it is)."""
    return EventMessage(kind=kind, detail=detail, **extra).model_dump(exclude_unset=True)
