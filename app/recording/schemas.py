"""JSON schemas of the recording channels (app.recording.topics), so Foxglove and other MCAP tools can show and
plot every field without knowing embody.

Each schema describes the message the channel carries; extra fields are allowed (a newer writer may add some).
"""

from __future__ import annotations

import json
from typing import Any, Final

from app.operator.angles import ANGLE_NAMES, N_ANGLES
from app.recording import topics


def _numbers(n: int | None = None, what: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": {"type": "number"}}
    if n is not None:
        out["minItems"] = out["maxItems"] = n
    if what:
        out["description"] = what
    return out


_TOOL: Final = {"type": "object", "properties": {"xyz": _numbers(3, "m, in the robot base frame"),
                                                  "quat_wxyz": _numbers(4)}}

SCHEMAS: Final[dict[str, tuple[str, dict[str, Any]]]] = {
    topics.META: ("embody.Meta", {
        "type": "object",
        "properties": {"name": {"type": "string"}, "kind": {"type": "string"}, "robot": {"type": "string"},
                       "model_id": {"type": ["string", "null"]}, "angle_names": {"type": "array"},
                       "started": {"type": "string", "description": "ISO UTC"}},
    }),
    topics.OPERATOR_FRAME: ("embody.OperatorFrame", {
        "type": "object",
        "properties": {"type": {"const": "frame"}, "seq": {"type": "integer"}, "t": {"type": ["number", "null"]},
                       "angles": _numbers(N_ANGLES, "deg, in this order: " + ", ".join(ANGLE_NAMES)),
                       "recv_t": {"type": "number", "description": "server monotonic receive time, s"}},
    }),
    topics.ROBOT_TARGET: ("embody.TargetMessage", {
        "type": "object",
        "properties": {"type": {"const": "target"}, "seq": {"type": "integer"},
                       "q": _numbers(None, "rad, as sent after the safety filter"),
                       "q_raw": _numbers(None, "rad, the model's output"), "tool": _TOOL,
                       "latency_us": {"type": "integer"}, "safety": {"type": "array", "items": {"type": "string"}},
                       "source": {"type": "string"}, "recv_t": {"type": "number"}},
    }),
    topics.ROBOT_STATE: ("embody.RobotState", {
        "type": "object",
        "properties": {"t": {"type": "number"}, "q": _numbers(None, "rad, measured"), "dq": _numbers(None, "rad/s"),
                       "tool": _TOOL},
    }),
    topics.EVENTS: ("embody.Event", {
        "type": "object",
        "properties": {"type": {"const": "event"}, "kind": {"type": "string"}, "detail": {"type": ["string", "null"]},
                       "t": {"type": "number"}},
    }),
    topics.DEMO_PAIR: ("embody.DemoPair", {
        "type": "object",
        "properties": {"t": {"type": "number", "description": "s from the start of the take"},
                       "angles": _numbers(N_ANGLES, "deg, the operator mimicking"),
                       "window": {"type": "array", "items": _numbers(14), "minItems": 2, "maxItems": 2,
                                  "description": "robot (cos q, sin q) at t and t + 100 ms"},
                       "latent": _numbers(None, "the active VAE encoder's mean of the window"),
                       "take": {"type": "integer"}, "action": {"type": "string"}},
    }),
}


def schema_bytes(topic: str) -> tuple[str, bytes]:
    """(schema name, JSON schema bytes) of a topic; a topic outside the contract gets a permissive schema."""
    name, schema = SCHEMAS.get(topic, ("embody.Any", {"type": "object"}))
    return name, json.dumps(schema).encode()
