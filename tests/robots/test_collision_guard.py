"""The safety filter with its collision guard: no command in contact, no step through a contact (checked by
coal on the same shapes, `collision_oracle`, and by which side of a wall the tool is on), MoveIt Servo's
slow-down, full speed away, singularity holds, and the demonstration and reach poses left alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.operator.actions import ACTIONS, action_trajectory
from app.robots import collision_kernel as ck
from app.robots.collision_guard import CollisionConfig, make_guard
from app.robots.description import get_robot
from app.robots.kinematics import Kinematics
from app.robots.safety import SafetyConfig, SafetyFilter
from app.robots.workcell import Box, Pose, Scene, default_scene
from tests.hypothesis_profiles import examples
from tests.robots.collision_oracle import CoalOracle

GEN3 = get_robot("gen3")
KIN = Kinematics(GEN3)
MODEL = get_robot("gen3").collision
LOWER, UPPER = GEN3.limits()
START = np.array(GEN3.start)
#: large steps (up to ~0.9 rad per call) so that a step can jump across a thin object
FAST = SafetyConfig(velocity_scale=20.0, acceleration_scale=200.0)
#: a 2 mm wall in front of the arm, too large to reach around
WALL_X = 0.7
WALL = Box(name="wall", shape="box", size=(0.002, 3.0, 3.0), pose=Pose(xyz=(WALL_X + 0.001, 0.0, 0.5)))
WALLED = Scene(objects=[*default_scene().objects, WALL])
#: configurations in contact (the model and coal agree): wrist into the base, forearm onto the table
WRIST_INTO_BASE = np.radians([-80.0, 88.0, -29.0, 146.0, -185.0, -35.0, 60.0])
FOREARM_INTO_TABLE = np.radians([0.0, 130.0, 0.0, -20.0, 0.0, 0.0, 0.0])
#: where a straight joint-space stream toward each starts (clear of everything by more than 4 cm)
WRIST_START = np.radians([-80.0, 19.0, -29.0, 146.0, -185.0, -35.0, 60.0])


DEFAULT = default_scene()
NORMAL = SafetyConfig()


def _filter(scene: Scene = DEFAULT, config: SafetyConfig = NORMAL, start: np.ndarray = START) -> SafetyFilter:
    f = SafetyFilter(GEN3, config, collision=make_guard(GEN3, scene))
    f.arm(start, 0.0)
    return f


def _words(actions: tuple[str, ...], prefix: str) -> list[str]:
    return [a for a in actions if a.startswith(prefix)]


def test_servo_scale_is_moveits_law():
    assert ck.servo_scale(0.02, 0.02) == 1.0
    assert ck.servo_scale(0.5, 0.02) == 1.0
    assert ck.servo_scale(0.0, 0.02) == pytest.approx(0.001)
    assert ck.servo_scale(-0.01, 0.02) == pytest.approx(0.001)
    assert ck.servo_scale(0.01, 0.02) == pytest.approx(math.sqrt(0.001))  # exponential: halfway is the root
    xs = np.linspace(0.0, 0.02, 50)
    assert np.all(np.diff([ck.servo_scale(x, 0.02) for x in xs]) > 0)


def test_the_known_collisions_are_in_contact_for_both_models():
    oracle = CoalOracle(MODEL, KIN, default_scene())
    guard = make_guard(GEN3)
    for q, pair in ((WRIST_INTO_BASE, "base_link"), (FOREARM_INTO_TABLE, "table")):
        a, b, d = guard.nearest(q)
        assert d < 0 and pair in (a, b)
        assert oracle.min_distance(q) < 0


@pytest.mark.parametrize(("start", "target", "names"), [
    (WRIST_START, WRIST_INTO_BASE, {"base_link", "bracelet_link"}),
    (START, FOREARM_INTO_TABLE, {"table"}),  # the wrist or the forearm, whichever the hulls bring first
])
@pytest.mark.parametrize("config", [SafetyConfig(), FAST], ids=["normal", "fast"])
def test_a_stream_into_a_known_collision_never_gets_there(start, target, names, config):
    oracle = CoalOracle(MODEL, KIN, default_scene())
    f = _filter(config=config, start=start)
    t, reported = 0.0, []
    for i in range(800):
        t += 0.005
        s = min(1.0, i / 400)
        r = f.filter(start + s * (target - start), t)
        assert oracle.min_distance(r.q) > 0.0
        reported += _words(r.actions, "collision_")
    assert reported and any(names <= set(w.split(":")[1].split("/")) for w in reported)
    assert np.abs(f.last_command - target).max() > 0.05


def test_the_tool_into_a_scene_box_is_held_before_contact():
    box = Box(name="crate", shape="box", size=(0.1, 0.4, 0.3), pose=Pose(xyz=(0.72, 0.0, 0.75)))
    scene = Scene(objects=[*default_scene().objects, box])
    oracle = CoalOracle(MODEL, KIN, scene)
    target = np.radians([0.0, 75.0, 0.0, -30.0, 0.0, -30.0, 0.0])  # reaching forward, into the crate
    assert oracle.min_distance(target) < 0
    f = _filter(scene, FAST)
    t, stops = 0.0, 0
    for _ in range(300):
        t += 0.005
        r = f.filter(target, t)
        stops += bool(_words(r.actions, "collision_stop:"))
        assert oracle.min_distance(r.q) > 0.0
    a, b, d = f.collision.nearest(f.last_command)
    assert "crate" in (a, b) and 0.0 < d < 0.02


def _tool_x(q: np.ndarray) -> float:
    return float(KIN.tool_position(q)[0])


event = st.tuples(
    st.floats(0.0, 0.06),  # dt
    st.one_of(
        st.lists(st.floats(-7.0, 7.0), min_size=7, max_size=7),  # anything in (or beyond) the joint ranges
        st.sampled_from([WRIST_INTO_BASE.tolist(), FOREARM_INTO_TABLE.tolist(),
                         np.radians([0.0, 90.0, 0.0, -20.0, 0.0, -10.0, 0.0]).tolist()]),  # through the wall
    ),
)


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(event, min_size=1, max_size=40))
def test_no_sequence_sends_a_contact_or_steps_through_one(events):
    oracle = CoalOracle(MODEL, KIN, WALLED)
    f = _filter(WALLED, FAST)
    assert _tool_x(START) < WALL_X
    t, prev = 0.0, f.last_command
    for dt, target in events:
        t += dt
        r = f.filter(np.array(target), t)
        assert oracle.min_distance(r.q) > 0.0
        for s in np.linspace(0.0, 1.0, 41)[1:-1]:  # along the step, by the independent model
            assert oracle.min_distance(prev + s * (r.q - prev)) > 0.0
        assert _tool_x(r.q) < WALL_X  # never on the wall's far side: no step jumped through it
        if not r.accepted:
            assert np.array_equal(r.q, prev)
        prev = r.q


def test_a_jump_across_a_thin_wall_is_held():
    beyond = np.radians([0.0, 90.0, 0.0, -20.0, 0.0, -10.0, 0.0])
    assert _tool_x(beyond) > WALL_X + 0.05
    f = _filter(WALLED, SafetyConfig(velocity_scale=200.0, acceleration_scale=1e5))
    r = f.filter(beyond, 0.05)  # one step could reach it: the wall is 2 mm thick
    assert _tool_x(r.q) < WALL_X
    assert not r.accepted and _words(r.actions, "collision_stop:") and "wall" in r.actions[-1]


def test_moving_away_from_a_near_contact_goes_at_full_speed():
    near = np.radians([15.0, 121.0, 60.0, -105.0, -45.0, -30.0, 0.0])
    guard = make_guard(GEN3)
    assert 0.0 < guard.nearest(near)[2] < 0.02
    f = _filter(start=near)
    plain = SafetyFilter(GEN3)
    plain.arm(near, 0.0)
    away = near.copy()
    away[1] -= 0.4  # the upper arm up, away from the table
    t = 0.0
    for _ in range(100):
        t += 0.005
        r, p = f.filter(away, t), plain.filter(away, t)
        assert not _words(r.actions, "collision_")
        np.testing.assert_array_equal(r.q, p.q)


def test_approaching_inside_the_threshold_is_slowed_and_reported():
    near = np.radians([15.0, 116.0, 60.0, -105.0, -45.0, -30.0, 0.0])
    f = _filter(start=near)
    plain = SafetyFilter(GEN3)
    plain.arm(near, 0.0)
    toward = near.copy()
    toward[1] += 0.1
    t = 0.0
    for _ in range(60):
        t += 0.005
        r, p = f.filter(toward, t), plain.filter(toward, t)
    slow = _words(r.actions, "collision_slowdown:")
    assert slow and slow[0].startswith("collision_slowdown:half_arm_2_link/table:")
    assert 0.0 < float(slow[0].rsplit(":", 1)[1]) < 0.02
    assert abs(r.q[1] - near[1]) < abs(p.q[1] - near[1])  # behind the unguarded filter


def test_a_stream_into_the_stretched_singularity_holds_before_30_and_leaves_freely():
    bent = np.radians([0.0, 20.0, 0.0, 40.0, 0.0, 20.0, 0.0])
    f = _filter(start=bent)
    t, words = 0.0, []
    for _ in range(600):
        t += 0.005
        r = f.filter(np.zeros(7), t)  # straight up: the tool cannot move vertically
        words += [a for a in r.actions if a.startswith("singularity_")]
        jac = KIN.jacobian(r.q) if hasattr(KIN, "jacobian") else None
        cond = f.collision.condition_number(r.q)
        assert cond < 30.0
        if jac is not None:
            assert np.linalg.cond(np.asarray(jac)[:3]) < 30.0
    assert any(w.startswith("singularity_slowdown:") for w in words)
    assert f.collision.condition_number(f.last_command) > 17.0
    r = f.filter(bent, t + 0.005)
    assert r.accepted and not _words(r.actions, "singularity_")


def test_every_demonstration_action_is_never_stopped_and_unchanged_unless_it_nears_the_table():
    """No demonstration is held; one that never brings a link within the scene threshold of the table (by the
    model, along its planned path) is sent bit for bit as without the guard. One does: shoulder extension with
    the elbow low brings the upper arm's elbow housing 1.82 cm from the table (the hulls' distance, which is
    Kinova's meshes' own: test_collision_model), inside MoveIt Servo's 2 cm; it is slowed on the way down
    (by at most 0.5 deg behind the unguarded filter), still reaches its lowest pose and ends where it would."""
    threshold = CollisionConfig().scene_threshold
    guard = make_guard(GEN3)
    slowed, near = set(), set()
    for action in ACTIONS:
        t, q = action_trajectory(action, 250.0)
        planned = min(guard.distances(qi).min() for qi in q)
        if planned < threshold:
            near.add(action.name)
        f = SafetyFilter(GEN3, collision=make_guard(GEN3))
        plain = SafetyFilter(GEN3)
        f.arm(q[0], 0.0)
        plain.arm(q[0], 0.0)
        same, lag, sent = True, 0.0, math.inf
        for ti, qi in zip(t, q, strict=True):
            r, p = f.filter(qi, ti + 0.004), plain.filter(qi, ti + 0.004)
            assert r.accepted, (action.name, r.actions)
            assert not _words(r.actions, "collision_stop") and not _words(r.actions, "singularity_"), action.name
            for w in _words(r.actions, "collision_slowdown:"):
                slowed.add(action.name)
                assert "/table:" in w and float(w.rsplit(":", 1)[1]) < threshold
            same &= np.array_equal(r.q, p.q)
            lag = max(lag, float(np.abs(r.q - p.q).max()))
            sent = min(sent, float(guard.distances(r.q).min()))
        assert same or action.name in slowed
        if action.name in slowed:
            assert lag < math.radians(0.5), (action.name, math.degrees(lag))
            assert sent == pytest.approx(planned, abs=1e-9)  # the lowest pose is reached
            np.testing.assert_array_equal(r.q, p.q)  # and it ends where it would
    assert slowed == near == {"shoulder-extension-15@low"}  # of 86
    low = min(guard.distances(qi).min() for qi in action_trajectory(
        next(a for a in ACTIONS if a.name == "shoulder-extension-15@low"), 250.0)[1])
    assert low == pytest.approx(0.0182, abs=5e-4)


def test_the_reach_experiments_poses_pass_unchanged():
    from app.console.targets import TARGETS
    from app.operator.model import NEUTRAL_ROBOT_DEG

    guard = make_guard(GEN3)
    poses = [np.radians(t.reference_deg) for t in TARGETS] + [np.radians(NEUTRAL_ROBOT_DEG), START]
    for q in poses:
        d = guard.distances(q)
        assert d.min() > CollisionConfig().scene_threshold
        assert guard.condition_number(q) < CollisionConfig().singularity_slowdown
        f = SafetyFilter(GEN3, collision=make_guard(GEN3))
        f.arm(q, 0.0)
        r = f.filter(q, 0.005)
        assert r.accepted and r.actions == ("soft_start",)
        np.testing.assert_array_equal(r.q, q)


def test_a_new_scene_counts_from_the_next_command_and_an_enclosing_box_can_be_left():
    f = _filter()
    home = f.last_command
    box = Box(name="cage", shape="box", size=(0.3, 0.3, 0.3), pose=Pose(xyz=tuple(KIN.tool_position(home))))
    f.collision.set_scene(Scene(objects=[box]))
    assert f.collision.nearest(home)[2] < 0  # the tool is inside it now
    deeper = f.filter(home, 0.005)
    assert deeper.accepted  # staying put is not coming closer
    up = home.copy()
    up[3] += 0.8  # the elbow straightens: every link in the box comes out, none goes deeper
    t, last_d = 0.005, f.collision.nearest(home)[2]
    for _ in range(200):
        t += 0.005
        r = f.filter(up, t)
        d = f.collision.nearest(r.q)[2]
        assert d >= last_d - 1e-12  # out of the contact only, never deeper
        last_d = d
    assert last_d > 0.0
