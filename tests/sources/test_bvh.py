"""BVH reading and conversion to the 12 operator angles: channel orders, joint names, anatomy, real CMU data."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.core.errors import FormatError
from app.operator.angles import PLAUSIBLE_HIGH_DEG, PLAUSIBLE_LOW_DEG
from app.sources.bvh import parse_bvh, read_bvh
from app.sources.formats import read_motion_file

AXIS_CHANNEL = {"X": "Xrotation", "Y": "Yrotation", "Z": "Zrotation"}
CMU_NAMES = ("RightShoulder", "RightArm", "RightForeArm", "RightHand")
COLLAR_NAMES = ("RightCollar", "RightShoulder", "RightElbow", "RightWrist")

# The skeleton below uses CMU's axes: +Y up, +X the body's left, +Z forward. C maps file -> ISB (fwd, up, right).
C = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
UP = np.array([0.0, 1.0, 0.0])


def write_bvh(path, order: str, names=CMU_NAMES, tpose: bool = False, frames=None, frame_time=1 / 60,
              world: Rotation | None = None):
    """A small skeleton (N-pose rest, or T-pose) with every joint on `order` channels; frames: list of
    {joint: Rotation} (unlisted joints: no rotation). `world` re-expresses the whole file in other axes
    (a Z-up exporter, a character facing another way): offsets rotated, local rotations conjugated."""
    girdle, upper, forearm, hand = names
    rot = " ".join(AXIS_CHANNEL[a] for a in order)
    q = world or Rotation.identity()

    def vec(x: float, y: float, z: float) -> str:
        return " ".join(f"{v:.8f}" for v in q.apply([x, y, z]))

    bone = (lambda n: vec(-n, 0, 0)) if tpose else (lambda n: vec(0, -n, 0))
    joints = ["Hips", "Spine", girdle, upper, forearm, hand, "Head"]
    text = f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {rot}
  JOINT Spine
  {{
    OFFSET {vec(0, 10, 0)}
    CHANNELS 3 {rot}
    JOINT {girdle}
    {{
      OFFSET {vec(-1, 2, 0)}
      CHANNELS 3 {rot}
      JOINT {upper}
      {{
        OFFSET {vec(-3, 0, 0)}
        CHANNELS 3 {rot}
        JOINT {forearm}
        {{
          OFFSET {bone(5)}
          CHANNELS 3 {rot}
          JOINT {hand}
          {{
            OFFSET {bone(4)}
            CHANNELS 3 {rot}
            End Site
            {{
              OFFSET {bone(1)}
            }}
          }}
        }}
      }}
    }}
    JOINT Head
    {{
      OFFSET {vec(0, 3, 0)}
      CHANNELS 3 {rot}
      End Site
      {{
        OFFSET {vec(0, 1, 0)}
      }}
    }}
  }}
}}
MOTION
Frames: {len(frames)}
Frame Time: {frame_time}
"""
    for frame in frames:
        values = [1.0, 90.0, -2.0]
        for j in joints:
            r = q * frame.get(j, Rotation.identity()) * q.inv()
            values += list(r.as_euler(order, degrees=True))
        text += " ".join(f"{v:.8f}" for v in values) + "\n"
    path.write_text(text)
    return path


def _world(xsens_xyz) -> Rotation:
    """A joint rotation given as MVN angles (x, y, z) deg, in file axes: ISB ZXY with MVN's x sign."""
    x, y, z = xsens_xyz
    r_isb = Rotation.from_euler("ZXY", [z, -x, y], degrees=True)
    return Rotation.from_matrix(C.T @ r_isb.as_matrix() @ C)


@pytest.mark.parametrize("names", [CMU_NAMES, COLLAR_NAMES], ids=["cmu-names", "collar-names"])
@pytest.mark.parametrize("order", ["ZYX", "ZXY", "YXZ", "XYZ"])
def test_known_rotations_come_back_for_every_channel_order(tmp_path, rng, order, names):
    external = Rotation.from_rotvec(-np.pi / 2 * UP)  # palms in -> palms forward (the documented zero pose)
    expected = np.column_stack([rng.uniform(-40, 40, (6, 12))])
    frames = []
    for angles in expected:
        g, s, e, w = (angles[3 * k:3 * k + 3] for k in range(4))
        frames.append({
            "Hips": Rotation.from_euler("XYZ", rng.uniform(-60, 60, 3), degrees=True),  # must not matter
            "Spine": Rotation.from_euler("XYZ", rng.uniform(-30, 30, 3), degrees=True),
            names[0]: _world(g),
            names[1]: _world(s),
            names[2]: _world(e) * external,
            names[3]: external.inv() * _world(w) * external,
        })
    track = read_bvh(write_bvh(tmp_path / f"{order}.bvh", order, names, frames=frames))
    assert f"arm chain {' -> '.join(names)}" in track.source
    np.testing.assert_allclose(track.angles, expected, atol=1e-4)


@pytest.mark.parametrize("world", [Rotation.from_euler("X", 90, degrees=True),  # Z-up exporter
                                   Rotation.from_euler("Y", 180, degrees=True),  # facing -Z
                                   Rotation.from_euler("XYZ", [20, -70, 35], degrees=True)],
                         ids=["z-up", "facing-back", "oblique"])
def test_angles_do_not_depend_on_the_file_axes(tmp_path, rng, world):
    frames = [{"Spine": Rotation.from_euler("ZXY", rng.uniform(-30, 30, 3), degrees=True),
               **{n: Rotation.from_euler("ZXY", rng.uniform(-35, 35, 3), degrees=True) for n in CMU_NAMES}}
              for _ in range(4)]
    reference = read_bvh(write_bvh(tmp_path / "ref.bvh", "ZXY", frames=frames)).angles
    turned = read_bvh(write_bvh(tmp_path / "turned.bvh", "YXZ", frames=frames, world=world)).angles
    np.testing.assert_allclose(turned, reference, atol=1e-4)


def _one_pose(tmp_path, joint_rotations, tpose=False, order="ZYX"):
    frames = [joint_rotations] * 3
    return read_bvh(write_bvh(tmp_path / "pose.bvh", order, tpose=tpose, frames=frames)).angles[0]


def test_rest_npose_reads_zero_except_pronation(tmp_path):
    a = _one_pose(tmp_path, {})
    expected = np.zeros(12)
    expected[7] = 90.0  # palms facing the body = forearm pronated 90 deg from the anatomical position
    np.testing.assert_allclose(a, expected, atol=1e-6)


def test_tpose_rest_is_ninety_degrees_of_shoulder_abduction(tmp_path):
    a = _one_pose(tmp_path, {}, tpose=True)
    assert a[3] == pytest.approx(90.0, abs=1e-4)  # jRightShoulder_x: abduction (y, z are in gimbal lock)
    np.testing.assert_allclose(a[6:], [0, 90, 0, 0, 0, 0], atol=1e-4)  # straight elbow, palms down, wrist 0


def test_arm_raised_forward_is_positive_shoulder_flexion(tmp_path):
    # about the body's right axis (file -X): the hanging arm swings forward to +Z
    a = _one_pose(tmp_path, {"RightArm": Rotation.from_rotvec(np.deg2rad(60) * np.array([-1.0, 0, 0]))})
    np.testing.assert_allclose(a[3:6], [0, 0, 60], atol=1e-6)


def test_arm_raised_sideways_is_positive_abduction(tmp_path):
    a = _one_pose(tmp_path, {"RightArm": Rotation.from_euler("Z", -45, degrees=True)})  # hand moves to -X
    np.testing.assert_allclose(a[3:6], [45, 0, 0], atol=1e-6)


def test_elbow_bend_is_positive_flexion_and_wrist_toward_palm_is_positive_flexion(tmp_path):
    a = _one_pose(tmp_path, {"RightForeArm": Rotation.from_rotvec(np.deg2rad(80) * np.array([-1.0, 0, 0])),
                             "RightHand": Rotation.from_euler("Z", 30, degrees=True)})
    np.testing.assert_allclose(a[6:9], [0, 90, 80], atol=1e-6)  # flexion 80, palms in (pronation 90)
    assert a[11] == pytest.approx(30.0, abs=1e-6)  # wrist flexion toward the palm (the body's midline)


def test_cmu_file_is_finite_human_and_continuous(shared_data):
    track = read_motion_file(shared_data / "cmu_example.bvh")
    assert "RightShoulder -> RightArm -> RightForeArm -> RightHand" in track.source
    assert track.rate_hz == pytest.approx(120.0, rel=1e-3)
    assert len(track) == 74 and track.notes[0].startswith("frame 0 is a reference pose")
    assert np.all(np.isfinite(track.angles))
    assert np.all(track.angles >= PLAUSIBLE_LOW_DEG) and np.all(track.angles <= PLAUSIBLE_HIGH_DEG)
    step = np.abs(np.diff(track.angles, axis=0)).max()
    assert step < 10.0, f"largest frame-to-frame change {step:.1f} deg at 120 Hz"
    assert np.ptp(track.angles[:, 5]) > 20.0  # the shoulder does move (not a frozen conversion)


def test_cmu_channels_are_read_per_joint(shared_data):
    bvh = parse_bvh(shared_data / "cmu_example.bvh")
    root = bvh.joints[0]
    assert root.channels == ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
    assert bvh.motion.shape == (75, sum(len(j.channels) for j in bvh.joints))


def test_wrong_value_count_names_the_line(tmp_path):
    path = write_bvh(tmp_path / "a.bvh", "ZXY", frames=[{}, {}])
    lines = path.read_text().splitlines()
    lines[-1] = " ".join(lines[-1].split()[:-2])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=f"line {len(lines)} \\(frame 1\\): 22 values.*24 channels"):
        read_bvh(path)


def test_unknown_channel_and_missing_arm_are_named(tmp_path):
    path = write_bvh(tmp_path / "a.bvh", "ZXY", frames=[{}])
    path.write_text(path.read_text().replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation Wrotation", 1))
    with pytest.raises(FormatError, match="line 9: joint 'Spine' has unknown channel 'Wrotation'"):
        read_bvh(path)
    path = write_bvh(tmp_path / "b.bvh", "ZXY", names=("A", "B", "C", "D"), frames=[{}])
    with pytest.raises(FormatError, match="no right hand joint.*Hips, Spine, A, B"):
        read_bvh(path)


def test_frame_count_mismatch_is_reported(tmp_path):
    path = write_bvh(tmp_path / "a.bvh", "ZXY", frames=[{}, {}])
    path.write_text(path.read_text().replace("Frames: 2", "Frames: 5"))
    with pytest.raises(FormatError, match="says 5 frames but the file has 2"):
        read_bvh(path)


def _mvnx_segment_orientations(path) -> tuple[list[str], np.ndarray]:
    """Segment labels and (F, S, 4) wxyz orientations of the normal frames of an MVNX file."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    ns = {"m": root.tag[1:].split("}")[0]}
    labels = [s.get("label") for s in root.iterfind(".//m:segments/m:segment", ns)]
    quats = [np.array(f.find("m:orientation", ns).text.split(), dtype=float).reshape(-1, 4)
             for f in root.iterfind(".//m:frames/m:frame", ns) if f.get("type") == "normal"]
    return labels, np.array(quats)


def test_conversion_reproduces_mvn_joint_angles_from_its_segment_orientations(shared_data, tmp_path):
    """The strongest check of the conversion: MVN's segments are the identity in its T-pose (palms down), so a
    BVH built from the export's segment orientations on a T-pose rest skeleton must convert to the very
    jointAngle values MVN wrote in the same file."""
    labels, quats = _mvnx_segment_orientations(shared_data / "test_mocap.mvnx")
    seg = {name: Rotation.from_quat(quats[:, labels.index(name)][:, [1, 2, 3, 0]])
           for name in ("Pelvis", "T8", "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand")}
    chain = [("Pelvis", None), ("T8", "Pelvis"), ("RightShoulder", "T8"), ("RightArm", "RightShoulder"),
             ("RightForeArm", "RightArm"), ("RightHand", "RightForeArm")]
    mvn = {"RightArm": "RightUpperArm"}
    local = {}
    for name, parent in chain:
        g = seg[mvn.get(name, name)]
        local[name] = g if parent is None else seg[mvn.get(parent, parent)].inv() * g
    # MVN axes: X forward, Y left, Z up; T-pose rest: the arm along -Y.
    offsets = {"Pelvis": (0, 0, 0), "T8": (0, 0, 0.4), "RightShoulder": (0, -0.03, 0.1),
               "RightArm": (0, -0.15, 0), "RightForeArm": (0, -0.3, 0), "RightHand": (0, -0.25, 0)}
    text = "HIERARCHY\n"
    for depth, (name, _parent) in enumerate(chain):
        kind = "ROOT" if depth == 0 else "JOINT"
        channels = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if depth == 0 \
            else "CHANNELS 3 Zrotation Xrotation Yrotation"
        text += f"{kind} {name}\n{{\nOFFSET {' '.join(map(str, offsets[name]))}\n{channels}\n"
    text += "End Site\n{\nOFFSET 0 -0.05 0\n}\n" + "}\n" * len(chain)
    n = quats.shape[0]
    euler = np.hstack([local[name].as_euler("ZXY", degrees=True) for name, _ in chain])  # (F, 18)
    motion = np.hstack([np.zeros((n, 3)), euler])
    text += f"MOTION\nFrames: {n}\nFrame Time: {1 / 60}\n"
    text += "\n".join(" ".join(f"{v:.10f}" for v in row) for row in motion) + "\n"
    (tmp_path / "from_mvnx.bvh").write_text(text)

    converted = read_bvh(tmp_path / "from_mvnx.bvh").angles
    mvn_angles = read_motion_file(shared_data / "test_mocap.mvnx").angles
    assert converted.shape == mvn_angles.shape == (112, 12)
    np.testing.assert_allclose(converted, mvn_angles, atol=0.005)  # MVNX writes 6 decimals


def test_skeleton_without_a_collar_joint_reads_zero_girdle(tmp_path, rng):
    shoulder = rng.uniform(-40, 40, 3)
    r = _world(shoulder)
    values = [0, 0, 0, 0, 0, 0, 0, 0, 0, *r.as_euler("YXZ", degrees=True), 0, 0, 0, 0, 0, 0]
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Chest
  {
    OFFSET 0 12 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    JOINT RightShoulder
    {
      OFFSET -4 1 0
      CHANNELS 3 Yrotation Xrotation Zrotation
      JOINT RightElbow
      {
        OFFSET 0 -5 0
        CHANNELS 3 Yrotation Xrotation Zrotation
        JOINT RightWrist
        {
          OFFSET 0 -4 0
          CHANNELS 3 Yrotation Xrotation Zrotation
          End Site
          {
            OFFSET 0 -1 0
          }
        }
      }
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.01
""" + " ".join(f"{v:.8f}" for v in values) + "\n"
    (tmp_path / "no_collar.bvh").write_text(text)
    track = read_bvh(tmp_path / "no_collar.bvh")
    assert "(no girdle joint) -> RightShoulder -> RightElbow -> RightWrist" in track.source
    np.testing.assert_allclose(track.angles[0, :3], 0.0, atol=1e-9)
    np.testing.assert_allclose(track.angles[0, 3:6], shoulder, atol=1e-5)
