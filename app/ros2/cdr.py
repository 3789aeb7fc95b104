"""Plain CDR (XCDR1) written and read with `struct`: the fast path for the messages sent and read every tick.

cyclonedds' Python serialiser walks a message field by field in Python, a cost that counts when the servo
loop sends one message and reads one every tick and the stand-in does both at 1 kHz. `CdrWriter` and
`CdrReader` do the same layout in a few `struct` calls: a 4-byte encapsulation header
(CDR_LE, or CDR_BE to read), then each field aligned to its size (8 at most) from the end of that header;
a string is its length with the NUL, its UTF-8 bytes and the NUL; a sequence is its length, then its elements.
`app.ros2.messages` uses them for JointState and JointTrajectory, and cyclonedds' own serialiser for anything
else; the tests check both paths byte for byte against rosbags and against each other.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Final

CDR_BE: Final = b"\x00\x00\x00\x00"
CDR_LE: Final = b"\x00\x01\x00\x00"


class CdrWriter:
    """Little-endian plain CDR into one growing buffer (the encapsulation header first)."""

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray(CDR_LE)

    def _align(self, n: int) -> None:
        pad = -(len(self._buf) - 4) % n
        if pad:
            self._buf += b"\0" * pad

    def i32(self, v: int) -> None:
        self._align(4)
        self._buf += struct.pack("<i", v)

    def u32(self, v: int) -> None:
        self._align(4)
        self._buf += struct.pack("<I", v)

    def string(self, s: str) -> None:
        raw = s.encode()
        self.u32(len(raw) + 1)
        self._buf += raw
        self._buf += b"\0"

    def strings(self, items: Sequence[str]) -> None:
        self.u32(len(items))
        for s in items:
            self.string(s)

    def f64s(self, values: Sequence[float]) -> int:
        """The sequence; returns where its first value sits in the buffer (for a caller that packs new values
        into the same layout later)."""
        n = len(values)
        self.u32(n)
        if n:
            self._align(8)
        at = len(self._buf)
        if n:
            self._buf += struct.pack(f"<{n}d", *values)
        return at

    def getvalue(self) -> bytes:
        return bytes(self._buf)


class CdrReader:
    """Plain CDR out of `data` (its encapsulation header says the byte order)."""

    __slots__ = ("_data", "_pos", "_e")

    def __init__(self, data: bytes | memoryview) -> None:
        head = bytes(data[:4])
        if head[:2] == CDR_LE[:2]:
            self._e = "<"
        elif head[:2] == CDR_BE[:2]:
            self._e = ">"
        else:
            raise ValueError(f"not plain CDR: encapsulation {head[:2].hex()}")
        self._data = data
        self._pos = 4

    def _align(self, n: int) -> None:
        self._pos += -(self._pos - 4) % n

    def i32(self) -> int:
        self._align(4)
        (v,) = struct.unpack_from(self._e + "i", self._data, self._pos)
        self._pos += 4
        return v

    def u32(self) -> int:
        self._align(4)
        (v,) = struct.unpack_from(self._e + "I", self._data, self._pos)
        self._pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self._pos + n > len(self._data):
            raise ValueError("a CDR string runs past the message")
        s = bytes(self._data[self._pos:self._pos + n - 1]).decode()
        self._pos += n
        return s

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self._count(5))]

    def f64s(self) -> list[float]:
        n = self._count(8)
        if not n:
            return []
        self._align(8)
        values = list(struct.unpack_from(f"{self._e}{n}d", self._data, self._pos))
        self._pos += 8 * n
        return values

    def _count(self, least_bytes: int) -> int:
        """A sequence's length, refused when its elements could not fit in what is left of the message."""
        n = self.u32()
        if n * least_bytes > len(self._data) - self._pos + 8:
            raise ValueError(f"a CDR sequence of {n} runs past the message")
        return n
