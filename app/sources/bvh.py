"""BVH motion-capture files, converted into the 12 operator angles.

Reading: the HIERARCHY (joints, OFFSETs, each joint's own CHANNELS list, so ZYX, ZXY, YXZ, XYZ and partial
channel sets all work) and the MOTION block (`Frames:`, `Frame Time:`, one line of channel values per frame).
A joint's rotation channels, in the order listed, compose as intrinsic rotations (`Zrotation Yrotation
Xrotation` is Rz @ Ry @ Rx, scipy's `from_euler("ZYX", ...)`), mapping the joint's frame into its parent's.

The right-arm chain is found by name and checked against the hierarchy: the hand (RightHand, RightWrist), then
the nearest ancestors that are the forearm (RightForeArm, RightElbow, RightLowerArm), the upper arm (RightArm,
RightUpperArm, or RightShoulder when a collar joint exists) and the shoulder girdle (RightShoulder, RightCollar,
RightClavicle; a skeleton without one reads girdle angles of zero). Prefixes such as `mixamorig:` are ignored.
Joints in between (twist/roll joints) are absorbed: every angle is computed from global orientations, not from
one joint's channels.

Conversion, for each of the four joints (parent segment P -> child segment S):

1. Body axes from the rest skeleton: *up* from the root to the girdle's parent (the thorax), *right* from the
   thorax to the upper-arm joint, *forward* = up x right. This gives the ISB frame (X forward, Y up, Z right) in
   the file's own coordinates whatever its up axis or facing direction.
2. Each segment's zero pose is the Xsens one: arms hanging at the sides with the palms facing forward (the
   anatomical position). The rest pose of a BVH file is usually a T-pose, so each arm segment gets a fixed
   offset D_S: the shortest rotation that brings its rest bone direction to hanging down, then (forearm and
   hand) a 90 deg external rotation about the bone that turns a palm facing the body into one facing forward.
   The girdle and thorax keep their rest orientation.
3. N_S = G_S @ D_S (G_S the segment's global orientation in that frame); the joint rotation is
   R = N_P^-1 @ N_S, the child's rotation relative to its parent measured from the zero pose, expressed in the
   parent's anatomical (ISB) axes, decomposed in the Xsens Euler order ZXY (R = Rz(z) Rx(x) Ry(y)).
4. Signs as MVN reports them: x (abduction, ulnar deviation) is negated, so abduction of the right arm is
   positive; y positive is internal rotation / pronation, z positive is flexion. Angles are unwrapped over
   time so a value crossing +-180 deg stays continuous.

This is MVN's own definition, not an approximation of it: MVN's segment orientations are the identity in its
T-pose (palms down), and a BVH built from the segment orientations of a real MVNX export on a T-pose rest
skeleton converts to the very `jointAngle` values MVN wrote in that file, all four joints, every frame, to
within the file's rounding (tests/sources/test_bvh.py).

Limits (what this is not): the anatomical frames come from bone directions only, so a skeleton's palms are
assumed to face down in a T-pose rest (in toward the body in an N-pose rest); a file whose rest pose twists
the forearm differently reads with a constant offset in pronation and in the wrist's axes, and one whose rest
pose is not straight-armed reads the bend as flexion. A BVH skeleton's joint centres and segment axes are the
animator's or the solver's, not a calibrated subject's, so the same motion captured by an MVN suit and by
another system agrees in shape, not to the degree. ZXY has its gimbal lock at
x = +-90 deg: a shoulder at 90 deg abduction (a T-pose) reads flexion and rotation that trade off against each
other, the same as MVN's own ZXY shoulder angles. Position channels are ignored (only rotations matter).
Many CMU conversions start with one reference (T-pose) frame followed by a jump to the motion: a first frame
whose step to the second is at least 30 deg and five times any later step is dropped, and the track says so.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from app.core.errors import FormatError
from app.sources.track import MotionTrack

ROTATION_CHANNELS = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
POSITION_CHANNELS = ("xposition", "yposition", "zposition")

# Candidate names (normalised: no prefix, lower case, no separators), in order of preference.
HAND_NAMES = ("righthand", "rightwrist", "rhand", "rwrist", "handr", "wristr")
FOREARM_NAMES = ("rightforearm", "rightelbow", "rightlowerarm", "rforearm", "relbow", "rlowerarm", "forearmr",
                 "lowerarmr")
UPPER_ARM_NAMES = ("rightarm", "rightupperarm", "rightshoulder", "rhumerus", "rupperarm", "rshoulder",
                   "upperarmr")
GIRDLE_NAMES = ("rightshoulder", "rightcollar", "rightclavicle", "rcollar", "rclavicle", "rshoulder",
                "clavicler", "shoulderr")


@dataclass
class Joint:
    name: str
    parent: int  # index into the joint list, -1 for the root
    offset: np.ndarray  # (3,) in the file's units, in the parent's frame
    channels: list[str]  # as written, e.g. ["Zrotation", "Xrotation", "Yrotation"]
    first_channel: int  # column of its first channel in a MOTION line
    line: int  # where it is declared, for error messages
    end_site: np.ndarray | None = None  # (3,) offset of an End Site child, if any


@dataclass
class BvhFile:
    joints: list[Joint]
    frame_time: float  # s
    motion: np.ndarray  # (F, total channels), as written (degrees for rotations)

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise KeyError(name)


def _norm(name: str) -> str:
    return re.sub(r"[\s_\-.]", "", re.split(r"[:|]", name)[-1]).lower()


def parse_bvh(path: str | Path) -> BvhFile:
    """Parse a BVH file; FormatError names the line that is wrong."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not a text file (byte {exc.start})") from None
    tokens = [(n, tok) for n, line in enumerate(lines, start=1) for tok in line.split()]
    pos = 0

    def take(what: str) -> tuple[int, str]:
        nonlocal pos
        if pos >= len(tokens):
            raise FormatError(f"{path}: file ends where {what} was expected")
        pos += 1
        return tokens[pos - 1]

    def expect(word: str) -> int:
        line, tok = take(repr(word))
        if tok.upper() != word.upper():
            raise FormatError(f"{path} line {line}: expected {word!r}, found {tok!r}")
        return line

    def number(what: str) -> float:
        line, tok = take(what)
        try:
            return float(tok)
        except ValueError:
            raise FormatError(f"{path} line {line}: {what} {tok!r} is not a number") from None

    expect("HIERARCHY")
    joints: list[Joint] = []
    n_channels = 0
    stack: list[int] = []  # open joint indices; -2 marks an End Site
    line, tok = take("ROOT")
    if tok.upper() != "ROOT":
        raise FormatError(f"{path} line {line}: expected ROOT, found {tok!r}")
    pending: tuple[str, int] | None = (take("the root's name")[1], line)
    while True:
        if pending is not None:
            name, decl_line = pending
            pending = None
            expect("{")
            expect("OFFSET")
            offset = np.array([number("OFFSET value") for _ in range(3)])
            line, tok = take("CHANNELS")
            if tok.upper() != "CHANNELS":
                raise FormatError(f"{path} line {line}: joint {name!r} needs a CHANNELS line, found {tok!r}")
            count_line, count_tok = take("the channel count")
            if not count_tok.isdigit():
                raise FormatError(f"{path} line {count_line}: channel count {count_tok!r} is not an integer")
            channels = [take("a channel name")[1] for _ in range(int(count_tok))]
            for ch in channels:
                if ch.lower() not in ROTATION_CHANNELS and ch.lower() not in POSITION_CHANNELS:
                    raise FormatError(f"{path} line {count_line}: joint {name!r} has unknown channel {ch!r} "
                                      f"(valid: Xposition Yposition Zposition Xrotation Yrotation Zrotation)")
            joints.append(Joint(name, stack[-1] if stack else -1, offset, channels, n_channels, decl_line))
            n_channels += len(channels)
            stack.append(len(joints) - 1)
            continue
        line, tok = take("JOINT, End Site or }")
        word = tok.upper()
        if word == "JOINT":
            if not stack or stack[-1] < 0:
                raise FormatError(f"{path} line {line}: JOINT outside a joint")
            pending = (take("a joint name")[1], line)
        elif word == "END":
            expect("Site")
            expect("{")
            expect("OFFSET")
            site = np.array([number("OFFSET value") for _ in range(3)])
            expect("}")
            if stack and stack[-1] >= 0 and joints[stack[-1]].end_site is None:
                joints[stack[-1]].end_site = site
        elif word == "}":
            if not stack:
                raise FormatError(f"{path} line {line}: unbalanced '}}'")
            stack.pop()
            if not stack:
                break
        else:
            raise FormatError(f"{path} line {line}: expected JOINT, End Site or '}}', found {tok!r}")
    expect("MOTION")
    frames_line = expect("Frames:")
    n_frames = number("frame count")
    if n_frames != int(n_frames) or n_frames < 1:
        raise FormatError(f"{path} line {frames_line}: Frames: must be a positive integer")
    expect("Frame")
    time_line = expect("Time:")
    frame_time = number("frame time")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise FormatError(f"{path} line {time_line}: Frame Time must be positive, got {frame_time}")
    first_data_line = tokens[pos][0] if pos < len(tokens) else len(lines) + 1
    data_lines = [(n, lines[n - 1]) for n in range(first_data_line, len(lines) + 1) if lines[n - 1].strip()]
    if len(data_lines) < n_frames:
        raise FormatError(f"{path}: the header says {int(n_frames)} frames but the file has {len(data_lines)}")
    motion = np.empty((int(n_frames), n_channels))
    for k, (n, text) in enumerate(data_lines[: int(n_frames)]):
        fields = text.split()
        if len(fields) != n_channels:
            raise FormatError(f"{path} line {n} (frame {k}): {len(fields)} values, the hierarchy has "
                              f"{n_channels} channels")
        try:
            motion[k] = [float(v) for v in fields]
        except ValueError:
            bad = next(v for v in fields if not _is_float(v))
            raise FormatError(f"{path} line {n} (frame {k}): {bad!r} is not a number") from None
        if not np.all(np.isfinite(motion[k])):
            raise FormatError(f"{path} line {n} (frame {k}): a value is not finite")
    if len(data_lines) > n_frames:
        raise FormatError(f"{path} line {data_lines[int(n_frames)][0]}: more frame lines than Frames: "
                          f"{int(n_frames)}")
    return BvhFile(joints, frame_time, motion)


def _is_float(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def local_rotations(bvh: BvhFile, j: int) -> Rotation:
    """The joint's rotation (F frames) into its parent's frame, from its channels in their written order."""
    joint = bvh.joints[j]
    axes = "".join(ROTATION_CHANNELS[c.lower()] for c in joint.channels if c.lower() in ROTATION_CHANNELS)
    if not axes:
        return Rotation.identity(bvh.motion.shape[0])
    cols = [joint.first_channel + i for i, c in enumerate(joint.channels) if c.lower() in ROTATION_CHANNELS]
    return Rotation.from_euler(axes, bvh.motion[:, cols], degrees=True)


def _ancestors(bvh: BvhFile, j: int) -> list[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = bvh.joints[j].parent
    return out  # j, parent, ..., root


def find_right_arm(bvh: BvhFile) -> tuple[int, int, int, int]:
    """(girdle, upper arm, forearm, hand) joint indices, by name, checked to form one chain."""
    names = [_norm(j.name) for j in bvh.joints]

    def nearest(candidates: tuple[str, ...], among: list[int]) -> int | None:
        for c in candidates:
            for j in among:
                if names[j] == c:
                    return j
        return None

    every = list(range(len(bvh.joints)))
    hand = nearest(HAND_NAMES, every)
    found = ", ".join(j.name for j in bvh.joints)
    if hand is None:
        raise FormatError(f"no right hand joint (one of RightHand, RightWrist); the file's joints are: {found}")
    # Walk up from the hand: the nearest ancestor of each kind (so RightShoulder is the upper arm when a
    # RightCollar sits above it, and the girdle when RightArm sits below it).
    up = _ancestors(bvh, hand)[1:]
    forearm = next((j for j in up if names[j] in FOREARM_NAMES), None)
    if forearm is None:
        raise FormatError(f"no forearm joint (RightForeArm, RightElbow) above {bvh.joints[hand].name}; "
                          f"joints: {found}")
    up = _ancestors(bvh, forearm)[1:]
    upper = next((j for j in up if names[j] in UPPER_ARM_NAMES), None)
    if upper is None:
        raise FormatError(f"no upper-arm joint (RightArm, RightShoulder) above {bvh.joints[forearm].name}; "
                          f"joints: {found}")
    up = _ancestors(bvh, upper)[1:]
    girdle = next((j for j in up if names[j] in GIRDLE_NAMES), None)
    if girdle is None:  # no clavicle joint: the upper arm hangs off the thorax, the girdle reads zero
        if bvh.joints[upper].parent < 0:
            raise FormatError(f"the upper arm {bvh.joints[upper].name} hangs off the root: no thorax to measure "
                              f"from; joints: {found}")
        return upper, upper, forearm, hand  # girdle == upper marks "none"
    if bvh.joints[girdle].parent < 0:
        raise FormatError(f"the girdle joint {bvh.joints[girdle].name} is the root: no thorax to measure from")
    return girdle, upper, forearm, hand


def _thorax_and_girdle(bvh: BvhFile, chain: tuple[int, int, int, int]) -> tuple[int, int]:
    """(thorax, girdle segment): without a girdle joint both are the upper arm's parent."""
    girdle, upper = chain[0], chain[1]
    if girdle == upper:
        parent = bvh.joints[upper].parent
        return parent, parent
    return bvh.joints[girdle].parent, girdle


def rest_positions(bvh: BvhFile) -> np.ndarray:
    """(J, 3) joint positions in the rest pose (all rotations zero), root at the origin."""
    pos = np.zeros((len(bvh.joints), 3))
    for i, j in enumerate(bvh.joints):
        if j.parent >= 0:
            pos[i] = pos[j.parent] + j.offset
    return pos


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise FormatError(f"cannot tell the body's axes: {what} has zero length in the rest pose")
    return v / n


def _shortest_arc(a: np.ndarray, b: np.ndarray, fallback_axis: np.ndarray) -> Rotation:
    """The smallest rotation taking unit vector a onto unit vector b."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        return Rotation.identity() if c > 0 else Rotation.from_rotvec(np.pi * fallback_axis)
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c))


def body_axes(bvh: BvhFile, chain: tuple[int, int, int, int]) -> np.ndarray:
    """C (3x3): rows forward, up, right in file coordinates; `C @ v` expresses a file vector in ISB axes."""
    pos = rest_positions(bvh)
    upper = chain[1]
    thorax, _ = _thorax_and_girdle(bvh, chain)
    up = pos[thorax] - pos[0]
    if np.linalg.norm(up) < 1e-9:  # thorax at the root: the head (or neck) tells where up is
        heads = [i for i, j in enumerate(bvh.joints) if "head" in _norm(j.name) or "neck" in _norm(j.name)]
        up = pos[heads[0]] - pos[0] if heads else up
    up = _unit(up, "root -> thorax")
    right = pos[upper] - pos[thorax]
    right = _unit(right - np.dot(right, up) * up, "thorax -> right upper arm")
    forward = np.cross(up, right)
    return np.vstack([forward, up, right])


def zero_pose_offsets(bvh: BvhFile, chain: tuple[int, int, int, int], C: np.ndarray) -> list[Rotation]:
    """D for (thorax, girdle, upper arm, forearm, hand): N_S = G_S @ D_S is the identity in the zero pose."""
    pos = rest_positions(bvh)
    _, upper, forearm, hand = chain
    forward, up, _right = C
    down = -up
    upper_bone = _unit(pos[forearm] - pos[upper], "the upper arm")
    forearm_bone = _unit(pos[hand] - pos[forearm], "the forearm")
    hang_upper = _shortest_arc(upper_bone, down, forward).inv()  # D = (rest -> hanging)^-1
    hang_forearm = _shortest_arc(forearm_bone, down, forward).inv()
    # Palms in -> palms forward is an external rotation about the (hanging) bone: -90 deg about up (ISB Y) for
    # the right arm. N_S = G_S @ D_S @ E^-1 is the identity when the forearm is in the anatomical position.
    external = Rotation.from_rotvec(-np.pi / 2 * up)
    return [Rotation.identity(), Rotation.identity(), hang_upper,
            hang_forearm * external.inv(), hang_forearm * external.inv()]


def bvh_angles(bvh: BvhFile) -> tuple[np.ndarray, tuple[str, str, str, str]]:
    """(F, 12) operator angles in degrees and the names of the four joints used."""
    chain = find_right_arm(bvh)
    C = body_axes(bvh, chain)
    offsets = zero_pose_offsets(bvh, chain, C)
    thorax, girdle = _thorax_and_girdle(bvh, chain)
    wanted = {thorax, girdle, *chain[1:]}
    globals_: dict[int, Rotation] = {}
    # Global orientation of every joint on the way from the root to the hand.
    for j in reversed(_ancestors(bvh, chain[3])):
        parent = bvh.joints[j].parent
        local = local_rotations(bvh, j)
        globals_[j] = local if parent < 0 else globals_[parent] * local
    missing = wanted - set(globals_)
    assert not missing, missing  # the chain is one path from the root by construction
    segments = [thorax, girdle, *chain[1:]]
    anatomical = [globals_[s] * d for s, d in zip(segments, offsets, strict=True)]  # N_S
    Cr = Rotation.from_matrix(C)
    out = np.empty((bvh.motion.shape[0], 12))
    for k in range(4):
        rel = anatomical[k].inv() * anatomical[k + 1]  # child relative to parent, in the parent's zero axes
        with warnings.catch_warnings():  # gimbal lock (x = +-90) is documented above, not news per frame
            warnings.simplefilter("ignore", UserWarning)
            zxy = (Cr * rel * Cr.inv()).as_euler("ZXY", degrees=True)  # (F, 3): z, x, y
        out[:, 3 * k] = -zxy[:, 1]  # MVN sign: right-arm abduction positive
        out[:, 3 * k + 1] = zxy[:, 2]
        out[:, 3 * k + 2] = zxy[:, 0]
    out = np.rad2deg(np.unwrap(np.deg2rad(out), axis=0))
    names = tuple(bvh.joints[j].name if k or chain[0] != chain[1] else "(no girdle joint)"
                  for k, j in enumerate(chain))
    return out, names  # type: ignore[return-value]


def read_bvh(path: str | Path) -> MotionTrack:
    """Read a BVH file as a MotionTrack (timestamps = frame index x Frame Time)."""
    bvh = parse_bvh(path)
    try:
        angles, names = bvh_angles(bvh)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from None
    t = np.arange(bvh.motion.shape[0]) * bvh.frame_time
    notes: list[str] = []
    if is_reference_frame(angles):
        angles, t = angles[1:], t[1:]
        notes.append("frame 0 is a reference pose (a jump to the motion that follows): skipped")
    track = MotionTrack(t, angles, 1.0 / bvh.frame_time,
                        f"BVH {path} ({len(t)} frames at {1.0 / bvh.frame_time:.4g} Hz; arm chain "
                        f"{' -> '.join(names)})")
    bad = track.implausible_frames()
    if bad:
        notes.append(f"{len(bad)} of {len(track)} frames outside the plausible human range (first: frame "
                     f"{bad[0][0]}: {bad[0][1][0]}); the service refuses those frames")
    return MotionTrack(track.t, track.angles, track.rate_hz, track.source, tuple(notes))


def is_reference_frame(angles: np.ndarray, min_jump_deg: float = 30.0, ratio: float = 5.0) -> bool:
    """Whether frame 0 is a T-pose/reference frame rather than motion (many CMU conversions start with one).

    It is when the step from frame 0 to 1 is at least `min_jump_deg` and `ratio` times the largest step in the
    rest of the file: no recorded motion jumps like that once and never again.
    """
    if angles.shape[0] < 3:
        return False
    steps = np.abs(np.diff(angles, axis=0)).max(axis=1)  # (F-1,) largest change of any angle per step
    return bool(steps[0] >= min_jump_deg and steps[0] >= ratio * steps[1:].max())
