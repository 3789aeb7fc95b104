"""The MCAP recording contract: one channel per stream, JSON messages with a JSON schema.

Recordings in `recordings/` open in Foxglove and any MCAP tool. Each channel carries the WebSocket message of
the same name (app.wire.messages) plus `recv_t`, the server's monotonic receive time in seconds. Log times are
nanoseconds of the server's wall clock.

| topic              | message                                   | written by                 |
|--------------------|-------------------------------------------|----------------------------|
| /operator/frame    | OperatorFrame + recv_t                    | every accepted frame       |
| /robot/target      | TargetMessage + recv_t                    | every target sent          |
| /robot/state       | {t, q, dq, tool}                          | the recorder at 50 Hz      |
| /events            | EventMessage                              | every event                |
| /demo/pair         | {t, angles, window (2x14), latent (10)}   | demonstration pairs        |
| /meta              | {name, kind, robot, model_id, angle_names} | once at the start         |
| /tf                | foxglove.FrameTransforms: arm links, operator's arm | with each measured state (<= 50 Hz) |
| /scene             | foxglove.SceneUpdate: links, operator, table, targets | at the start, then every 1 s |

The tool pose of a teleoperation session is the `tool` field of each /robot/target message (xyz and quat_wxyz
of the sent configuration); /robot/state carries the measured one. Demonstration recordings add `action`,
`via_deg`, `lag_s` and `take` to /meta and `take`, `action` to each /demo/pair. The JSON schema of every channel
is in app.recording.schemas; app.recording.recorder writes, app.recording.store reads (crashed files too).
`/tf` and `/scene` carry Foxglove's own messages with Foxglove's JSON schemas (app.recording.foxglove), so
Foxglove's 3D panel shows the arm and the operator moving.
"""

from typing import Final, Literal, get_args

OPERATOR_FRAME: Final = "/operator/frame"
ROBOT_TARGET: Final = "/robot/target"
ROBOT_STATE: Final = "/robot/state"
EVENTS: Final = "/events"
DEMO_PAIR: Final = "/demo/pair"
META: Final = "/meta"
TF: Final = "/tf"
SCENE: Final = "/scene"
ALL_TOPICS: Final = (META, OPERATOR_FRAME, ROBOT_TARGET, ROBOT_STATE, EVENTS, DEMO_PAIR, TF, SCENE)
RecordingKind = Literal["teleop", "demonstration", "calibration"]
RECORDING_KINDS: Final[tuple[str, ...]] = get_args(RecordingKind)
