"""The Xsens MVN network streamer's UDP protocol, for joint angles (pure parsing: no sockets, no clocks).

All big-endian. A datagram is a 24-byte header then a payload:

    offset size  field
    0      6     ID string: ASCII "MXTP" + two-digit message type ("MXTP20": joint angles)
    6      4     u32 sample counter
    10     1     u8 datagram counter: index of this datagram within the sample; bit 7 set on the last one
    11     1     u8 number of items in this datagram
    12     4     u32 time code (ms)
    16     1     u8 character id
    17     1     u8 number of body segments
    18     1     u8 number of props
    19     1     u8 number of finger-tracking segments
    20     2     reserved
    22     2     u16 payload size (bytes after the header)

Message type 20 items are 20 bytes: i32 parent connection id, i32 child connection id (256 x segment id + point
id), then three float32 rotations in degrees about x, y, z (the MVN joint angle, ZXY Euler). The right arm is
the joints T8 -> RightShoulder (5 -> 8), RightShoulder -> RightUpperArm (8 -> 9), RightUpperArm -> RightForeArm
(9 -> 10), RightForeArm -> RightHand (10 -> 11): jRightT4Shoulder, jRightShoulder, jRightElbow, jRightWrist.

A sample may span several datagrams; `SampleAssembler` puts them back together (in any order) and emits a
sample once its last datagram (bit 7) and all before it are in. Other message types, other characters,
truncated or malformed datagrams and samples that never complete are ignored and counted, never raised: a
bridge must keep running whatever arrives on its port.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from app.operator.angles import N_ANGLES

HEADER = struct.Struct(">6sIBBIBBBB2sH")  # 24 bytes
ITEM = struct.Struct(">ii3f")  # 20 bytes
HEADER_SIZE = HEADER.size
ITEM_SIZE = ITEM.size
JOINT_ANGLES = 20
LAST_DATAGRAM = 0x80
RESTART_GAP = 1000  # a sample counter this far behind the last one means the streamer restarted

#: (parent segment id, child segment id) of the four right-arm joints, in app.operator.angles.JOINTS order.
RIGHT_ARM_PAIRS: tuple[tuple[int, int], ...] = ((5, 8), (8, 9), (9, 10), (10, 11))


@dataclass(frozen=True)
class Header:
    message_type: int  # 20 for joint angles; -1 when the two digits are not a number
    sample_counter: int
    datagram_index: int  # 0, 1, ... within the sample
    is_last: bool  # bit 7 of the datagram counter
    n_items: int
    time_code_ms: int
    character_id: int
    n_segments: int
    n_props: int
    n_finger_segments: int
    payload_size: int


@dataclass(frozen=True)
class JointAngleSample:
    sample_counter: int
    time_code_ms: int
    character_id: int
    joints: dict[tuple[int, int], tuple[float, float, float]]  # (parent seg, child seg) -> (x, y, z) deg

    def right_arm(self) -> np.ndarray | None:
        """The 12 operator angles (app.operator.angles order), or None when a right-arm joint is missing."""
        try:
            return np.array([v for pair in RIGHT_ARM_PAIRS for v in self.joints[pair]], dtype=float)
        except KeyError:
            return None


class ProtocolError(ValueError):
    """A datagram that is not a well-formed MXTP message (the text says what is wrong)."""


def parse_header(data: bytes) -> Header:
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"truncated: {len(data)} bytes, the header alone is {HEADER_SIZE}")
    ident, sample, dgram, n_items, tc, char, n_seg, n_props, n_fingers, _reserved, size = HEADER.unpack_from(data)
    if ident[:4] != b"MXTP":
        raise ProtocolError(f"not an MXTP datagram (starts with {ident[:4]!r})")
    digits = ident[4:6]
    message_type = int(digits) if digits.isdigit() else -1
    return Header(message_type, sample, dgram & 0x7F, bool(dgram & LAST_DATAGRAM), n_items, tc, char, n_seg,
                  n_props, n_fingers, size)


def parse_joint_items(header: Header, data: bytes) -> list[tuple[int, int, float, float, float]]:
    """The (parent id, child id, x, y, z) items of a type-20 datagram; ProtocolError when truncated."""
    payload = data[HEADER_SIZE:]
    if len(payload) < header.payload_size:
        raise ProtocolError(f"truncated: payload {len(payload)} bytes, the header says {header.payload_size}")
    need = header.n_items * ITEM_SIZE
    if header.payload_size < need:
        raise ProtocolError(f"truncated: {header.n_items} items need {need} payload bytes, the header says "
                            f"{header.payload_size}")
    return [ITEM.unpack_from(payload, k * ITEM_SIZE) for k in range(header.n_items)]


def build_datagram(sample_counter: int, items: list[tuple[int, int, float, float, float]], *,
                   time_code_ms: int = 0, datagram_index: int = 0, last: bool = True, character_id: int = 0,
                   message_type: int = JOINT_ANGLES, n_segments: int = 23) -> bytes:
    """A datagram in the streamer's format (tests, benchmarks and simulators build theirs with this)."""
    payload = b"".join(ITEM.pack(*item) for item in items)
    header = HEADER.pack(f"MXTP{message_type:02d}".encode(), sample_counter,
                         (datagram_index & 0x7F) | (LAST_DATAGRAM if last else 0), len(items), time_code_ms,
                         character_id, n_segments, 0, 0, b"\0\0", len(payload))
    return header + payload


def right_arm_items(angles_deg: np.ndarray, point_id: int = 0) -> list[tuple[int, int, float, float, float]]:
    """Type-20 items for the four right-arm joints from 12 angles (the inverse of JointAngleSample.right_arm)."""
    a = np.asarray(angles_deg, dtype=float).reshape(len(RIGHT_ARM_PAIRS), 3)
    return [(256 * p + point_id, 256 * c + point_id, *map(float, a[k]))
            for k, (p, c) in enumerate(RIGHT_ARM_PAIRS)]


@dataclass
class ProtocolCounters:
    datagrams: int = 0
    samples: int = 0  # complete joint-angle samples emitted
    other_types: int = 0
    other_characters: int = 0
    truncated: int = 0
    malformed: int = 0  # not MXTP, or items that do not parse
    incomplete_samples: int = 0  # samples abandoned because a later one completed first, or that overflowed
    duplicate_datagrams: int = 0
    restarts: int = 0  # the sample counter jumped far back (MVN restarted streaming)
    stale_datagrams: int = 0  # datagrams of a sample older than one already emitted
    by_type: dict[int, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in self.__dict__.items() if k != "by_type"}


@dataclass
class _Partial:
    time_code_ms: int
    parts: dict[int, list[tuple[int, int, float, float, float]]]
    last_index: int | None = None


class SampleAssembler:
    """Turns datagrams into complete joint-angle samples for one character."""

    def __init__(self, character_id: int = 0, max_pending: int = 8) -> None:
        self.character_id = character_id
        self.max_pending = max_pending
        self.counters = ProtocolCounters()
        self._pending: dict[int, _Partial] = {}
        self._last_emitted: int | None = None

    def feed(self, data: bytes) -> JointAngleSample | None:
        """One datagram in; a complete sample out when this datagram completed one."""
        c = self.counters
        c.datagrams += 1
        try:
            header = parse_header(data)
        except ProtocolError as exc:
            if str(exc).startswith("truncated"):
                c.truncated += 1
            else:
                c.malformed += 1
            return None
        c.by_type[header.message_type] = c.by_type.get(header.message_type, 0) + 1
        if header.message_type != JOINT_ANGLES:
            c.other_types += 1
            return None
        if header.character_id != self.character_id:
            c.other_characters += 1
            return None
        try:
            items = parse_joint_items(header, data)
        except ProtocolError:
            c.truncated += 1
            return None
        sample = header.sample_counter
        if self._last_emitted is not None and RESTART_GAP < (self._last_emitted - sample) % (1 << 32) < (1 << 31):
            c.restarts += 1  # the streamer restarted (its counter went far back): start afresh
            self._last_emitted = None
            self._pending.clear()
        if self._last_emitted is not None and _older_or_same(sample, self._last_emitted):
            c.stale_datagrams += 1
            return None
        partial = self._pending.get(sample)
        if partial is None:
            partial = self._pending[sample] = _Partial(header.time_code_ms, {})
            if len(self._pending) > self.max_pending:
                oldest = max(self._pending, key=lambda s: (sample - s) % (1 << 32))
                del self._pending[oldest]
                c.incomplete_samples += 1
        if header.datagram_index in partial.parts:
            c.duplicate_datagrams += 1
            return None
        partial.parts[header.datagram_index] = items
        if header.is_last:
            partial.last_index = header.datagram_index
        if partial.last_index is None or len(partial.parts) < partial.last_index + 1:
            return None
        if any(i not in partial.parts for i in range(partial.last_index + 1)):
            return None
        del self._pending[sample]
        # Samples older than this one can no longer be useful to a real-time consumer.
        for s in [s for s in self._pending if _older_or_same(s, sample)]:
            del self._pending[s]
            c.incomplete_samples += 1
        self._last_emitted = sample
        c.samples += 1
        joints = {(p // 256, ch // 256): (x, y, z)
                  for i in range(partial.last_index + 1) for p, ch, x, y, z in partial.parts[i]}
        return JointAngleSample(sample, partial.time_code_ms, header.character_id, joints)


def _older_or_same(a: int, b: int) -> bool:
    """Whether sample counter a is at or before b, allowing for u32 wrap-around."""
    return ((b - a) % (1 << 32)) < (1 << 31)


assert HEADER_SIZE == 24 and ITEM_SIZE == 20 and len(RIGHT_ARM_PAIRS) * 3 == N_ANGLES
