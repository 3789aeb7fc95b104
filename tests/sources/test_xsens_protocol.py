"""The MVN network streamer protocol parser: header fields, items, reassembly, and what is ignored."""

from __future__ import annotations

import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.sources.xsens_protocol import (
    HEADER_SIZE,
    ITEM_SIZE,
    RIGHT_ARM_PAIRS,
    SampleAssembler,
    build_datagram,
    parse_header,
    parse_joint_items,
    right_arm_items,
)
from tests.hypothesis_profiles import examples

ANGLES = np.arange(12, dtype=float) * 1.5 - 7.0


def _other_joints() -> list[tuple[int, int, float, float, float]]:
    # pelvis -> L5, T8 -> neck, left arm: joints the bridge must skip (point ids non-zero on purpose)
    return [(256 * 1 + 2, 256 * 2 + 1, 1.0, 2.0, 3.0), (256 * 5 + 4, 256 * 6 + 1, 4.0, 5.0, 6.0),
            (256 * 5 + 7, 256 * 12 + 1, 7.0, 8.0, 9.0)]


def test_header_layout_is_big_endian_24_bytes():
    data = build_datagram(0x01020304, right_arm_items(ANGLES), time_code_ms=0x0A0B0C0D, datagram_index=3,
                          last=True, character_id=2)
    assert data[:6] == b"MXTP20"
    assert data[6:10] == b"\x01\x02\x03\x04"
    assert data[10] == 0x83  # index 3, bit 7: last
    assert data[11] == 4  # items
    assert data[12:16] == b"\x0a\x0b\x0c\x0d"
    assert data[16] == 2
    assert struct.unpack(">H", data[22:24])[0] == 4 * ITEM_SIZE == len(data) - HEADER_SIZE
    h = parse_header(data)
    assert (h.message_type, h.sample_counter, h.datagram_index, h.is_last, h.n_items, h.time_code_ms,
            h.character_id) == (20, 0x01020304, 3, True, 4, 0x0A0B0C0D, 2)


def test_items_hold_connection_ids_and_float32_degrees():
    data = build_datagram(7, right_arm_items(ANGLES, point_id=3))
    items = parse_joint_items(parse_header(data), data)
    assert [(p, c) for p, c, *_ in items] == [(256 * a + 3, 256 * b + 3) for a, b in RIGHT_ARM_PAIRS]


def test_hand_packed_datagram_from_the_spec_is_understood():
    """Written byte by byte from the protocol description, not with build_datagram."""
    rot = [(1.0, 2.0, 3.0), (10.5, -20.25, 30.0), (-45.0, 5.5, 60.0), (0.25, -0.5, 12.0)]
    payload = b"".join(struct.pack(">ii3f", 256 * p + 1, 256 * c + 0, *r)
                       for (p, c), r in zip(RIGHT_ARM_PAIRS, rot, strict=True))
    header = (b"MXTP20" + struct.pack(">I", 42) + bytes([0x80, 4]) + struct.pack(">I", 12345)
              + bytes([0, 23, 0, 0]) + b"\0\0" + struct.pack(">H", len(payload)))
    assert len(header) == 24
    sample = SampleAssembler().feed(header + payload)
    assert sample is not None and sample.sample_counter == 42 and sample.time_code_ms == 12345
    np.testing.assert_array_equal(sample.right_arm(), np.array(rot).reshape(-1))


def test_single_datagram_sample_gives_the_right_arm_in_order():
    asm = SampleAssembler()
    items = _other_joints() + right_arm_items(ANGLES)[::-1]  # any item order
    sample = asm.feed(build_datagram(1, items, time_code_ms=1500))
    assert sample is not None and sample.time_code_ms == 1500
    np.testing.assert_allclose(sample.right_arm(), ANGLES, atol=1e-5)  # float32 precision
    assert asm.counters.samples == 1


def test_sample_split_over_datagrams_is_reassembled_in_any_order():
    asm = SampleAssembler()
    items = _other_joints() + right_arm_items(ANGLES)
    parts = [items[0:3], items[3:5], items[5:7]]
    d = [build_datagram(9, p, datagram_index=i, last=(i == 2), time_code_ms=900) for i, p in enumerate(parts)]
    assert asm.feed(d[2]) is None  # the last arrives first: bit 7 seen, but 0 and 1 missing
    assert asm.feed(d[0]) is None
    sample = asm.feed(d[1])
    assert sample is not None
    np.testing.assert_allclose(sample.right_arm(), ANGLES, atol=1e-5)
    assert asm.feed(d[1]) is None and asm.counters.stale_datagrams == 1  # a late duplicate is not re-emitted


def test_other_types_characters_and_truncated_datagrams_are_ignored_and_counted():
    asm = SampleAssembler(character_id=0)
    good = build_datagram(5, right_arm_items(ANGLES))
    assert asm.feed(build_datagram(5, right_arm_items(ANGLES), message_type=2)) is None  # pose (quaternions)
    assert asm.feed(build_datagram(5, right_arm_items(ANGLES), message_type=13)) is None  # time code
    assert asm.feed(build_datagram(5, right_arm_items(ANGLES), character_id=1)) is None
    assert asm.feed(good[:HEADER_SIZE - 1]) is None  # header cut
    assert asm.feed(good[:-7]) is None  # payload cut
    lying = bytearray(good)
    lying[11] = 9  # claims 9 items, carries 4
    assert asm.feed(bytes(lying)) is None
    assert asm.feed(b"HELLO there, not MXTP at all....") is None
    c = asm.counters
    assert (c.other_types, c.other_characters, c.truncated, c.malformed, c.samples) == (2, 1, 3, 1, 0)
    assert asm.feed(good) is not None and asm.counters.samples == 1


def test_incomplete_sample_is_abandoned_when_a_newer_one_completes():
    asm = SampleAssembler()
    items = right_arm_items(ANGLES)
    assert asm.feed(build_datagram(10, items[:2], datagram_index=0, last=False)) is None  # its end never comes
    assert asm.feed(build_datagram(11, items)) is not None
    assert asm.counters.incomplete_samples == 1
    assert asm.feed(build_datagram(10, items[2:], datagram_index=1, last=True)) is None  # too late now


def test_sample_without_right_arm_gives_none():
    asm = SampleAssembler()
    sample = asm.feed(build_datagram(1, _other_joints() + right_arm_items(ANGLES)[:3]))
    assert sample is not None and sample.right_arm() is None


def test_streamer_restart_is_followed():
    asm = SampleAssembler()
    items = right_arm_items(ANGLES)
    assert asm.feed(build_datagram(50_000, items)) is not None
    assert asm.feed(build_datagram(0, items)) is not None  # MVN restarted: counter back to 0
    assert asm.counters.restarts == 1
    assert asm.feed(build_datagram(1, items)) is not None and asm.counters.samples == 3


def test_sample_counter_wraps_around():
    asm = SampleAssembler()
    items = right_arm_items(ANGLES)
    assert asm.feed(build_datagram(2**32 - 1, items)) is not None
    assert asm.feed(build_datagram(0, items)) is not None  # one after the last u32
    assert asm.counters.restarts == 0 and asm.counters.samples == 2


@settings(max_examples=examples(300), deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=200),
                          st.builds(lambda k, cut, flip: _damaged(k, cut, flip),
                                    st.integers(0, 2**32 - 1), st.integers(0, 120), st.integers(0, 119))),
                max_size=20))
def test_whatever_arrives_the_parser_never_raises(datagrams):
    asm = SampleAssembler()
    for d in datagrams:
        sample = asm.feed(d)
        if sample is not None and sample.right_arm() is not None:
            assert sample.right_arm().shape == (12,)
    c = asm.counters
    assert c.datagrams == len(datagrams)


def _damaged(sample: int, cut: int, flip: int) -> bytes:
    """A valid datagram, truncated at `cut` bytes from the end and with one byte flipped."""
    d = bytearray(build_datagram(sample, right_arm_items(ANGLES)))
    d[flip % len(d)] ^= 0xFF
    return bytes(d[: max(0, len(d) - cut)])
