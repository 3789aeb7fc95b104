"""The WebSocket contract is defined once: what the service and the socket send validates against the models in
app.wire.messages, and the MCAP channel schemas and the OpenAPI document are generated from those models."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import orjson
import pytest
import websockets
from pydantic import ValidationError

from app.main import create_app
from app.recording import topics
from app.recording.schemas import SCHEMAS, model_schema
from app.wire.messages import (
    MESSAGES,
    TARGET_KEYS,
    ErrorMessage,
    EventMessage,
    Pong,
    TargetMessage,
    Welcome,
)
from tests.live import server_settings
from tests.teleop.helpers import NEUTRAL, covered, frame, recv_json, recv_until, send_paced, wave


def _targets_of_a_session(make_server) -> list[str]:
    """Run a server through smooth frames, a jump the safety filter clamps, a console command and an e-stop;
    return the texts a subscriber received."""
    with make_server() as live:
        async def session() -> list[str]:
            async with websockets.connect(live.robot_url) as robot, websockets.connect(live.operator_url) as op:
                await recv_json(op)  # welcome
                await send_paced(op, [frame(seq, wave(seq)) for seq in range(30)], 100.0)
                jump = list(NEUTRAL)
                jump[5] = 150.0  # a large step: clamped by the velocity bound
                await op.send(frame(30, jump))
                await asyncio.sleep(0.05)
                live.service.command_direct(np.zeros(7), source="demonstration")
                await asyncio.sleep(0.05)
                live.service.estop("test")
                await asyncio.sleep(0.05)
                await op.send(frame(31, NEUTRAL))
                got = []
                while True:
                    text = await asyncio.wait_for(robot.recv(), 5)
                    got.append(text)
                    if orjson.loads(text).get("seq") == 31:
                        return got

        return asyncio.run(asyncio.wait_for(session(), 60))


def test_every_target_the_servo_loop_emits_validates_against_the_model(make_server):
    texts = _targets_of_a_session(make_server)
    targets = [orjson.loads(t) for t in texts if orjson.loads(t)["type"] == "target"]
    assert covered(targets) == [*range(31), -1, 31]
    required = {name for name, f in TargetMessage.model_fields.items() if f.is_required()}
    for msg in targets:
        TargetMessage.model_validate(msg)  # extra="forbid": a key the model lacks fails here
        assert required <= set(msg) <= set(TARGET_KEYS)
        assert len(msg["q"]) == 7 and len(msg["tool"]["quat_wxyz"]) == 4
    assert any(msg["safety"] for msg in targets)  # the clamped jump and the e-stop say what the filter did
    assert [m["source"] for m in targets if "source" in m] == ["demonstration"]
    assert targets[-1]["seq"] == 31 and targets[-2]["seq"] == -1
    assert all(isinstance(m["tick"], int) and isinstance(m["late_us"], int) for m in targets)
    events = [json.loads(t) for t in texts if json.loads(t)["type"] == "event"]
    assert [e["kind"] for e in events if e["kind"] != "operator"] == ["estop"]
    assert EventMessage.model_validate(events[-1]).t is not None


def test_a_target_key_the_model_does_not_name_is_refused():
    msg = {"type": "target", "seq": 1, "q": [0.0] * 7, "q_raw": [0.0] * 7,
           "tool": {"xyz": [0.0] * 3, "quat_wxyz": [1.0, 0, 0, 0]}, "latency_us": 5, "safety": []}
    TargetMessage.model_validate(msg)
    with pytest.raises(ValidationError, match="(?s)q_filtered.*Extra inputs are not permitted"):
        TargetMessage.model_validate({**msg, "q_filtered": [0.0] * 7})


def test_the_operator_socket_speaks_the_models(make_server):
    """welcome, error, pong and the takeover event, as the socket sends them, parse as their models."""
    with make_server() as live:
        async def scenario() -> list[dict]:
            got = []
            async with websockets.connect(live.operator_url + "?name=first") as first:
                got.append(await recv_json(first))  # welcome
                await first.send(json.dumps({"type": "ping", "seq": 7}))
                got.append(await recv_until(first, lambda m: m["type"] == "pong"))
                await first.send(frame(1, [float("nan")] * 12).replace("NaN", "1e999"))
                got.append(await recv_until(first, lambda m: m["type"] == "error"))
                async with websockets.connect(live.operator_url + "?name=second") as second:
                    got.append(await recv_json(second))  # error: another operator drives
                    await second.send(json.dumps({"type": "hello", "takeover": True, "name": "second"}))
                    got.append(await recv_until(second, lambda m: m["type"] == "welcome"))
                    got.append(await recv_until(first, lambda m: m["type"] == "event"))
            return got

        welcome, pong, error, busy, took_over, event = asyncio.run(asyncio.wait_for(scenario(), 30))
    assert Welcome.model_validate(welcome).model == live.service.active.id
    assert welcome["angle_order"] == "app.operator.angles.ANGLE_NAMES"
    assert Pong.model_validate(pong).seq == 7
    assert ErrorMessage.model_validate(error).seq == 1
    assert ErrorMessage.model_validate(busy).seq is None and "another operator" in busy["detail"]
    assert Welcome.model_validate(took_over).took_over == "first"
    assert EventMessage.model_validate(event).model_extra == {"taken_over_by": "second"}


def _refs(node) -> list[str]:
    if isinstance(node, dict):
        own = [node["$ref"]] if "$ref" in node else []
        return own + [r for v in node.values() for r in _refs(v)]
    if isinstance(node, list):
        return [r for v in node for r in _refs(v)]
    return []


def test_recording_schemas_are_the_message_models_plus_receive_time():
    for topic, model in ((topics.OPERATOR_FRAME, MESSAGES["frame"]), (topics.ROBOT_TARGET, TargetMessage)):
        name, schema = SCHEMAS[topic]
        assert name == f"embody.{model.__name__}"
        assert list(schema["properties"]) == [*model.model_fields, "recv_t"]
        assert _refs(schema) == [] and "additionalProperties" not in json.dumps(schema)
    tool = SCHEMAS[topics.ROBOT_TARGET][1]["properties"]["tool"]
    assert tool["properties"]["xyz"]["maxItems"] == 3 and tool["type"] == "object"
    assert SCHEMAS[topics.OPERATOR_FRAME][1]["properties"]["t"]["type"] == ["number", "null"]
    assert list(SCHEMAS[topics.EVENTS][1]["properties"]) == list(EventMessage.model_fields)
    assert model_schema(Pong, extra={"type": "number"})["properties"]["extra"] == {"type": "number"}


def test_the_openapi_document_carries_every_message(tmp_path):
    spec = create_app(server_settings(tmp_path)).openapi()
    schemas = spec["components"]["schemas"]
    for model in MESSAGES.values():
        assert schemas[model.__name__]["properties"]["type"]["const"] == model.model_fields["type"].default
    for ref in _refs(schemas):
        assert ref.removeprefix("#/components/schemas/") in schemas
    assert "/api/health" in spec["paths"]


def test_every_event_kind_the_servo_loop_and_the_drivers_emit_is_named_in_the_wire():
    from app.robots.ros2_driver import EVENT_KINDS as DRIVER_EVENTS
    from app.wire.messages import EVENT_KINDS

    assert set(DRIVER_EVENTS) <= set(EVENT_KINDS)
    assert {"servo_down", "servo_up", "estop", "reset", "watchdog_hold"} <= set(EVENT_KINDS)
