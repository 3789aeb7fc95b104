"""JSON schemas of the recording channels (app.recording.topics), so Foxglove and other MCAP tools can show and
plot every field without knowing embody.

The channels that carry a WebSocket message (frames, targets, events) take its schema from the pydantic model in
app.wire.messages, with `recv_t` added; each schema is self-contained (no `$ref`), and extra fields are allowed
(a newer writer may add some).
"""

from __future__ import annotations

import json
from typing import Any, Final

from pydantic import BaseModel

from app.operator.angles import N_ANGLES
from app.recording import topics
from app.recording.foxglove import FRAME_TRANSFORMS, SCENE_UPDATE, foxglove_schema
from app.wire.messages import EventMessage, OperatorFrame, TargetMessage


def _numbers(n: int | None = None, what: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": {"type": "number"}}
    if n is not None:
        out["minItems"] = out["maxItems"] = n
    if what:
        out["description"] = what
    return out


_RECV_T: Final = {"type": "number", "description": "server monotonic receive time, s"}


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """`node` with every local `$ref` replaced by its definition, and `anyOf [X, null]` written as X or null."""
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    if not isinstance(node, dict):
        return node
    if "$ref" in node:
        return _inline(defs[node["$ref"].rsplit("/", 1)[-1]], defs)
    out = {k: _inline(v, defs) for k, v in node.items() if k not in ("$defs", "additionalProperties", "title")}
    options = out.get("anyOf")
    if options and len(options) == 2 and {"type": "null"} in options:
        (other,) = [o for o in options if o != {"type": "null"}]
        if isinstance(other.get("type"), str):
            del out["anyOf"]
            out = {**other, **out, "type": [other["type"], "null"]}
    return out


def model_schema(model: type[BaseModel], **extra: dict[str, Any]) -> dict[str, Any]:
    """The JSON schema of a message model as a recording channel's schema, plus `extra` properties."""
    schema = model.model_json_schema(mode="serialization")
    out = _inline(schema, schema.get("$defs", {}))
    out["properties"] = {**out["properties"], **extra}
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
    topics.OPERATOR_FRAME: ("embody.OperatorFrame", model_schema(OperatorFrame, recv_t=_RECV_T)),
    topics.ROBOT_TARGET: ("embody.TargetMessage", model_schema(TargetMessage, recv_t=_RECV_T)),
    topics.ROBOT_STATE: ("embody.RobotState", {
        "type": "object",
        "properties": {"t": {"type": "number"}, "q": _numbers(None, "rad, measured"), "dq": _numbers(None, "rad/s"),
                       "tool": _TOOL},
    }),
    topics.EVENTS: ("embody.Event", model_schema(EventMessage)),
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

#: Channels of Foxglove's own messages, with Foxglove's published schemas (app.recording.foxglove).
FOXGLOVE_TOPICS: Final = {topics.TF: FRAME_TRANSFORMS, topics.SCENE: SCENE_UPDATE}


def schema_bytes(topic: str) -> tuple[str, bytes]:
    """(schema name, JSON schema bytes) of a topic; a topic outside the contract gets a permissive schema."""
    if topic in FOXGLOVE_TOPICS:
        name = FOXGLOVE_TOPICS[topic]
        return name, json.dumps(foxglove_schema(name)).encode()
    name, schema = SCHEMAS.get(topic, ("embody.Any", {"type": "object"}))
    return name, json.dumps(schema).encode()
