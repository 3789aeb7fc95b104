"""Targets say which operator angles were outside the active model's input range, and by how much; the command
is the one at the range's edge."""

from __future__ import annotations

import asyncio

import numpy as np
import websockets

from app.operator.angles import index
from app.wire.messages import TargetMessage
from tests.teleop.helpers import frame, recv_json, recv_until


def test_a_frame_beyond_the_range_is_flagged_and_held_at_the_edge(live_server):
    ranges = live_server.service.active.pipeline.ranges
    inside = ((ranges.low + ranges.high) / 2).tolist()
    e = index("jRightElbow_z")
    edge = list(inside)
    edge[e] = float(ranges.high[e])
    beyond = list(inside)
    beyond[e] = float(ranges.high[e]) + 12.5

    async def scenario():
        async with websockets.connect(live_server.robot_url) as robot, \
                websockets.connect(live_server.operator_url) as op:
            await recv_json(op)  # welcome
            out = []
            for seq, angles in enumerate((inside, beyond, edge)):
                await op.send(frame(seq, angles))
                out.append(await recv_until(robot, lambda m, s=seq: m["type"] == "target" and m["seq"] == s))
            return out

    t_inside, t_beyond, t_edge = asyncio.run(asyncio.wait_for(scenario(), 60))
    for t in (t_inside, t_beyond, t_edge):
        TargetMessage.model_validate(t)  # the field is part of the message's one definition
    assert t_inside["out_of_range"] == {} and t_edge["out_of_range"] == {}
    assert t_beyond["out_of_range"] == {"jRightElbow_z": 12.5}
    assert np.array_equal(t_beyond["q_raw"], t_edge["q_raw"])  # saturated: the edge's command
    assert live_server.service.live.snapshot.out_of_range == {}


def test_the_console_status_line_names_the_clamped_angle():
    from app.console.panel import Panel

    assert Panel.range_text({}) == ""
    text = Panel.range_text({"jRightElbow_z": 12.5})
    assert "OUTSIDE THE MODEL'S RANGE" in text and "elbow flexion/extension +12.5 deg" in text
