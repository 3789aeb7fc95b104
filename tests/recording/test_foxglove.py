"""Foxglove's 3D panel: `/tf` and `/scene` follow Foxglove's published JSON schemas and put the arm, the operator,
the table and the targets where they are."""

from __future__ import annotations

import json

import httpx
import jsonschema
import numpy as np
import pytest

from app.console.targets import TARGETS
from app.operator.angles import index
from app.recording import topics
from app.recording.foxglove import (
    CHEST,
    FRAME_TRANSFORMS,
    KEEP_OUT_COLOR,
    PLANE_THICKNESS,
    SCENE_UPDATE,
    SCHEMA_DIR,
    SEGMENTS,
    TABLE_COLOR,
    FoxgloveScene,
    euler_zxy_wxyz,
    foxglove_schema,
    joint_rotation,
    matrix_to_wxyz,
    target_boxes,
)
from app.recording.store import read_messages
from app.robots.workcell import OPERATOR_MAX, OPERATOR_MIN, SCENE_ADAPTER, TABLE_SIZE, default_scene
from tests.recording.test_recordings import run, stream


def validator(name: str) -> jsonschema.protocols.Validator:
    schema = foxglove_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _matrix(q: dict) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()


def world_poses(msg: dict, root: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every frame of a FrameTransforms message composed down to `root`: {frame: (R, p)}."""
    by_child = {t["child_frame_id"]: t for t in msg["transforms"]}
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {root: (np.eye(3), np.zeros(3))}

    def pose(frame: str) -> tuple[np.ndarray, np.ndarray]:
        if frame not in out:
            t = by_child[frame]
            r0, p0 = pose(t["parent_frame_id"])
            tr = t["translation"]
            out[frame] = (r0 @ _matrix(t["rotation"]), p0 + r0 @ np.array([tr["x"], tr["y"], tr["z"]]))
        return out[frame]

    for child in by_child:
        pose(child)
    return out


@pytest.fixture(scope="module")
def scene(gen3):
    return FoxgloveScene(gen3, target_boxes(TARGETS))


def test_the_schemas_are_foxgloves_own(gen3):
    for name in (FRAME_TRANSFORMS, SCENE_UPDATE):
        schema = foxglove_schema(name)
        assert schema["title"] == name and "foxglove-sdk" in schema["$comment"]
        assert json.loads((SCHEMA_DIR / f"{name.split('.')[1]}.json").read_text()) == schema
        jsonschema.validators.validator_for(schema).check_schema(schema)


def test_transforms_follow_the_schema_and_place_every_link_by_forward_kinematics(scene, gen3, kin, rng):
    v = validator(FRAME_TRANSFORMS)
    lower, upper = kin.lower, kin.upper
    for _ in range(20):
        q = rng.uniform(np.maximum(lower, -3), np.minimum(upper, 3))
        angles = rng.uniform(-40, 40, 12)
        msg = scene.transforms(1_700_000_000_123_456_789, q, angles)
        v.validate(msg)
        assert msg["transforms"][0]["timestamp"] == {"sec": 1_700_000_000, "nsec": 123_456_789}
        poses = world_poses(msg, gen3.base_frame)
        expected = kin.link_poses(q)
        assert set(expected) - {gen3.base_frame} <= set(poses)
        for link, pose in expected.items():
            np.testing.assert_allclose(poses[link][1], pose.translation, atol=1e-9)
            np.testing.assert_allclose(poses[link][0], pose.rotation, atol=1e-9)
    broken = scene.transforms(0, gen3.start, None)
    del broken["transforms"][0]["rotation"]
    with pytest.raises(jsonschema.ValidationError):
        v.validate(broken)


def test_each_segments_quaternion_is_its_joint_rotation(rng):
    """/tf's operator segments take their quaternion straight from the Xsens angles: the same rotation as the
    composed matrices, w >= 0, over every angle and both signs of x."""
    for _ in range(500):
        angles = rng.uniform(-180, 180, 12)
        for seg in SEGMENTS:
            for x_sign in (seg.x_sign, -seg.x_sign):
                got = euler_zxy_wxyz(*(angles[index(f"{seg.joint}_{a}")] for a in "xyz"), x_sign)
                np.testing.assert_allclose(got, matrix_to_wxyz(joint_rotation(angles, seg.joint, x_sign)),
                                           atol=1e-12)
                assert got[0] >= 0 and abs(np.linalg.norm(got) - 1) < 1e-12


def _hand_end(scene, angles) -> np.ndarray:
    poses = world_poses(scene.transforms(0, None, angles), scene.base)
    r, p = poses["operator/hand"]
    return p + r @ np.array([0.0, -0.09, 0.0])


def test_the_operators_arm_moves_as_the_xsens_angles_say(scene):
    shoulder = np.array(CHEST) + np.array([0.0, -0.18, 0.0])  # the right shoulder: the person's right (-y)
    length = 0.30 + 0.26 + 0.09
    rest = _hand_end(scene, np.zeros(12))
    np.testing.assert_allclose(rest, shoulder + [0.0, 0.0, -length], atol=1e-9)  # hanging down
    flexed = np.zeros(12)
    flexed[index("jRightShoulder_z")] = 90.0
    np.testing.assert_allclose(_hand_end(scene, flexed), shoulder + [length, 0.0, 0.0], atol=1e-9)  # forward
    abducted = np.zeros(12)
    abducted[index("jRightShoulder_x")] = 90.0
    np.testing.assert_allclose(_hand_end(scene, abducted), shoulder + [0.0, -length, 0.0], atol=1e-9)  # sideways
    elbow = np.zeros(12)
    elbow[index("jRightElbow_z")] = 90.0  # forearm and hand forward, upper arm still down
    np.testing.assert_allclose(_hand_end(scene, elbow), shoulder + [0.35, 0.0, -0.30], atol=1e-9)


def test_the_operator_stands_in_the_workcells_keep_out_box(scene):
    """The operator Foxglove draws is where the filter keeps the arm out: every segment of the arm at rest, and
    the chest, inside the workcell's operator box."""
    poses = world_poses(scene.transforms(0, None, np.zeros(12)), scene.base)
    points = [p for name, (_, p) in poses.items() if name.startswith("operator")] + [np.array(CHEST)]
    assert len(points) >= 5
    for p in points:
        assert np.all(p >= np.array(OPERATOR_MIN)) and np.all(p <= np.array(OPERATOR_MAX)), p


def test_scene_follows_the_schema_and_holds_links_operator_table_and_targets(scene, gen3):
    msg = scene.scene(5_000_000_001)
    validator(SCENE_UPDATE).validate(msg)
    ids = {e["id"]: e for e in msg["entities"]}
    links = [n for n in scene.kin.link_frames if n != gen3.base_frame]
    # every link but the last carries a rod to the next one, as long as that link's offset in the URDF
    for link, child in zip([gen3.base_frame, *links[:-1]], links, strict=True):
        rod = ids[f"robot/{link}"]["cylinders"][0]
        assert ids[f"robot/{link}"]["frame_id"] == link and ids[f"robot/{link}"]["frame_locked"] is True
        offset = (scene.kin.link_poses(gen3.start)[link].inverse() * scene.kin.link_poses(gen3.start)[child])
        assert rod["size"]["z"] == pytest.approx(np.linalg.norm(offset.translation), abs=1e-9)
    # the workcell's own objects (the default: the table and the operator's keep-out box), from its definition
    assert sorted(i for i in ids if i.startswith("workcell/")) == ["workcell/operator", "workcell/table"]
    table = ids["workcell/table"]["cubes"][0]
    top = table["pose"]["position"]["z"] + table["size"]["z"] / 2
    assert top == pytest.approx(0.0) and [table["size"][a] for a in "xyz"] == list(TABLE_SIZE)
    assert table["color"]["a"] == TABLE_COLOR[3] == 1.0
    keep_out = ids["workcell/operator"]["cubes"][0]
    centre = np.array([keep_out["pose"]["position"][a] for a in "xyz"])
    size = np.array([keep_out["size"][a] for a in "xyz"])
    np.testing.assert_allclose(centre - size / 2, OPERATOR_MIN, atol=1e-12)
    np.testing.assert_allclose(centre + size / 2, OPERATOR_MAX, atol=1e-12)
    assert keep_out["color"]["a"] == KEEP_OUT_COLOR[3] < 1.0
    targets = [e for i, e in ids.items() if i.startswith("target/")]
    assert len(targets) == len(TARGETS) == 3
    for entity, target in zip(targets, TARGETS, strict=True):
        cube = entity["cubes"][0]
        centre = np.array([cube["pose"]["position"][a] for a in "xyz"])
        # the box's front face is the target surface: its centre lies depth/2 behind the target's centre
        np.testing.assert_allclose(centre + target.normal * target.depth / 2, target.centre, atol=1e-9)
    for seg in ("operator/trunk", "operator/upper_arm", "operator/forearm", "operator/hand"):
        assert ids[seg]["cylinders"]


def test_every_workcell_shape_is_drawn_and_an_object_that_leaves_is_deleted(gen3):
    cell = {"scene": SCENE_ADAPTER.validate_python({"objects": [
        {"name": "floor", "shape": "plane", "pose": {"xyz": [0, 0, -0.8]}},
        {"name": "wall", "shape": "plane", "pose": {"xyz": [0, 0.9, 0], "rpy": [1.5707963267948966, 0, 0]}},
        {"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.5, 0.2, 0.3]}},
        {"name": "post", "shape": "cylinder", "radius": 0.05, "length": 0.6,
         "pose": {"xyz": [0.4, -0.4, 0.3], "rpy": [0.3, 0.2, 0.1]}},
        {"name": "crate", "shape": "box", "size": [0.2, 0.3, 0.4], "pose": {"xyz": [0.6, 0, 0.2]}},
        {"name": "stored", "shape": "box", "size": [1, 1, 1], "enabled": False},
    ]})}
    scene = FoxgloveScene(gen3, cell=lambda: cell["scene"])
    v = validator(SCENE_UPDATE)
    msg = scene.scene(1)
    v.validate(msg)
    ids = {e["id"]: e for e in msg["entities"] if e["id"].startswith("workcell/")}
    assert sorted(ids) == ["workcell/ball", "workcell/crate", "workcell/floor", "workcell/post", "workcell/wall"]
    ball = ids["workcell/ball"]["spheres"][0]
    assert [ball["size"][a] for a in "xyz"] == [0.2, 0.2, 0.2] and ball["pose"]["position"]["z"] == 0.3
    post = ids["workcell/post"]["cylinders"][0]
    assert [post["size"][a] for a in "xyz"] == [0.1, 0.1, 0.6]
    np.testing.assert_allclose(_matrix(post["pose"]["orientation"]), cell["scene"].objects[3].pose.rotation(),
                               atol=1e-9)
    floor = ids["workcell/floor"]["cubes"][0]  # a slab whose top is the plane's surface
    assert floor["pose"]["position"]["z"] + floor["size"]["z"] / 2 == pytest.approx(-0.8)
    assert floor["size"]["z"] == PLANE_THICKNESS and floor["color"]["a"] == 1.0  # below the mount: opaque
    wall = ids["workcell/wall"]["cubes"][0]  # under its surface: on the far side, +y
    assert wall["pose"]["position"]["y"] == pytest.approx(0.9 + PLANE_THICKNESS / 2)
    assert wall["color"]["a"] < 1.0 and ids["workcell/crate"]["cubes"][0]["color"]["a"] < 1.0
    assert msg["deletions"] == []

    # the workcell changes (PUT /api/scene): the next message draws the new one and deletes what left it
    cell["scene"] = default_scene()
    msg = scene.scene(2_000_000_000)
    v.validate(msg)
    assert sorted(e["id"] for e in msg["entities"] if e["id"].startswith("workcell/")) == [
        "workcell/operator", "workcell/table"]
    assert msg["deletions"] == [{"timestamp": {"sec": 2, "nsec": 0}, "type": 0, "id": f"workcell/{n}"}
                                for n in ("ball", "crate", "floor", "post", "wall")]
    assert scene.scene(3)["deletions"] == []


def test_a_recording_carries_tf_and_scene_with_foxgloves_schemas(rec_server):
    live = rec_server
    live.service.scene_targets = target_boxes(TARGETS)
    with httpx.Client(base_url=live.http_url) as http:
        rec = http.post("/api/recordings", json={"name": "fox"}).json()
        run(stream(live.operator_url, 150, service=live.service))
        info = http.post(f"/api/recordings/{rec['id']}/stop").json()
    path = live.service.settings.recordings_dir / rec["file"]
    assert info["messages"][topics.TF] >= 40  # 50 Hz for >= 1.5 s, beside the states
    assert abs(info["messages"][topics.TF] - info["messages"][topics.ROBOT_STATE]) <= 2
    assert info["messages"][topics.SCENE] >= 2  # at the start and every second

    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    chans = {c.topic: c for c in summary.channels.values()}
    for topic, name in ((topics.TF, FRAME_TRANSFORMS), (topics.SCENE, SCENE_UPDATE)):
        schema = summary.schemas[chans[topic].schema_id]
        assert (schema.name, schema.encoding, chans[topic].message_encoding) == (name, "jsonschema", "json")
        assert json.loads(schema.data) == foxglove_schema(name)

    v_tf, v_scene = validator(FRAME_TRANSFORMS), validator(SCENE_UPDATE)
    states = {}
    angles_seen = []
    from app.robots.kinematics import Kinematics

    kin = Kinematics(live.service.description)
    n_tf = 0
    for topic, log_ns, msg in read_messages(path, (topics.TF, topics.SCENE, topics.ROBOT_STATE)):
        if topic == topics.ROBOT_STATE:
            states[log_ns] = msg["q"]
        elif topic == topics.TF:
            v_tf.validate(msg)
            n_tf += 1
            stamp = msg["transforms"][0]["timestamp"]
            assert stamp["sec"] * 10**9 + stamp["nsec"] == log_ns
            q = states[log_ns]  # the /tf of a state carries that state's log time and pose
            ee = next(t for t in msg["transforms"] if t["child_frame_id"] == "end_effector_link")
            expected = kin.link_poses(np.array(q))["end_effector_link"].translation
            np.testing.assert_allclose([ee["translation"][a] for a in "xyz"], expected, atol=1e-9)
            arm = next(t for t in msg["transforms"] if t["child_frame_id"] == "operator/upper_arm")
            angles_seen.append(arm["rotation"]["w"])
        else:
            v_scene.validate(msg)
            assert len([e for e in msg["entities"] if e["id"].startswith("target/")]) == 3
    assert n_tf == info["messages"][topics.TF]
    assert np.ptp(angles_seen) > 0.01  # the operator's upper arm moved with the streamed frames


def test_a_recording_without_robot_states_takes_tf_from_its_targets(tmp_path, gen3):
    """Demonstration takes are recorded without a state sampler: /tf follows the targets (their measured joints
    when they carry them), at most every 20 ms of log time."""
    from app.recording.recorder import Recorder

    path = tmp_path / "take-20260101T000000Z.mcap"
    rec = Recorder(path, name="take", kind="demonstration", meta={"robot": "gen3"}, foxglove=FoxgloveScene(gen3))
    t0 = 1_760_000_000_000_000_000
    q = np.array(gen3.start, dtype=float)
    for i in range(200):  # 1 s at 200 Hz
        rec.add(topics.OPERATOR_FRAME, {"type": "frame", "seq": i, "angles": [float(i % 30)] * 12}, t0 + i * 5_000_000)
        measured = (q + 0.001 * i).tolist()
        rec.add(topics.ROBOT_TARGET, {"type": "target", "seq": i, "q": q.tolist(), "q_measured": measured,
                                      "tool": {"xyz": [0, 0, 0], "quat_wxyz": [1, 0, 0, 0]}},
                t0 + i * 5_000_000 + 1000)
    info = rec.stop()
    assert 45 <= info["messages"][topics.TF] <= 51
    kin = FoxgloveScene(gen3).kin
    v = validator(FRAME_TRANSFORMS)
    targets = {log_ns: m for t, log_ns, m in read_messages(path, [topics.ROBOT_TARGET])}
    for _, log_ns, msg in read_messages(path, [topics.TF]):
        v.validate(msg)
        wrist = next(t for t in msg["transforms"] if t["child_frame_id"] == "bracelet_link")
        expected = kin.link_poses(np.array(targets[log_ns]["q_measured"]))["bracelet_link"].translation
        np.testing.assert_allclose([wrist["translation"][a] for a in "xyz"], expected, atol=1e-9)
