"""compass_data: the 16-byte packet of eight headings (the thesis's FIFO, docs/algorithm.md).

Owns `HeadingPacket`. Pure, stdlib only; any thread or event loop.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

from protocol._validate import (
    U32_MAX,
    check_finite,
    check_int,
    check_length,
    int_tuple,
)
from protocol.errors import ErrorKind, ProtocolError
from protocol.gatt import (
    HEADING_INVALID,
    HEADINGS_PER_PACKET,
)
from protocol.scales import (
    HEADING_DEG_PER_COUNT,
)

__all__ = [
    "HEADING_COUNTS_PER_TURN",
    "HEADING_PACKET_LENGTH",
    "HeadingPacket",
]

HEADING_PACKET_LENGTH = 2 * HEADINGS_PER_PACKET
HEADING_COUNTS_PER_TURN = 3600
# Integer reciprocal of the scale: 3599 / 10 == 359.9, whereas 3599 * 0.1 == 359.90000000000003.
_HEADING_COUNTS_PER_DEG = round(1 / HEADING_DEG_PER_COUNT)


@dataclass(frozen=True)
class HeadingPacket:
    """compass_data: eight headings of consecutive samples, first_counter .. first_counter+7.

    `headings_deg[i]` is the heading of sample first_counter+i in degrees, [0, 360) at 0.1 deg
    resolution, or None for "no valid heading". The constructor rounds to 0.1 deg and wraps
    (359.96 -> 0.0, -0.5 -> 359.5).
    """

    first_counter: int
    headings_deg: tuple[float | None, ...]

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "first_counter", check_int("first_counter", self.first_counter, 0, U32_MAX)
        )
        if (
            isinstance(self.headings_deg, str | bytes)
            or len(self.headings_deg) != HEADINGS_PER_PACKET
        ):
            raise ProtocolError(
                ErrorKind.RANGE,
                f"a heading packet holds {HEADINGS_PER_PACKET} headings, "
                f"got {len(self.headings_deg)}",
            )
        counts = tuple(_heading_to_counts(i, h) for i, h in enumerate(self.headings_deg))
        object.__setattr__(self, "headings_deg", tuple(_counts_to_heading(c) for c in counts))

    @property
    def headings_decideg(self) -> tuple[int, ...]:
        """The wire values: 0..3599 in 0.1 deg, HEADING_INVALID (0xFFF) for None."""
        return tuple(_heading_to_counts(i, h) for i, h in enumerate(self.headings_deg))

    @property
    def counters(self) -> tuple[int, ...]:
        """The sample counter of each heading (wraps at 2**32)."""
        return tuple((self.first_counter + i) & U32_MAX for i in range(HEADINGS_PER_PACKET))

    @classmethod
    def from_decideg(cls, first_counter: int, headings_decideg: Sequence[int]) -> Self:
        """Build from wire values (0..3599, or 0xFFF for no valid heading)."""
        values = int_tuple("headings_decideg", headings_decideg, HEADINGS_PER_PACKET, 0, 0xFFF)
        return cls(first_counter, tuple(_counts_to_heading(_check_heading_word(v)) for v in values))

    @classmethod
    def from_bytes(cls, data: bytes) -> Self:
        """Decode the 16-byte value; heading words 3600..4094 are refused."""
        data = check_length("compass_data", data, HEADING_PACKET_LENGTH)
        words = struct.unpack("<8H", data)
        counter = 0
        for i, word in enumerate(words):
            counter |= (word >> 12) << (4 * i)
        headings = tuple(_counts_to_heading(_check_heading_word(w & 0x0FFF)) for w in words)
        return cls(counter, headings)

    def __bytes__(self) -> bytes:
        words = (
            (d & 0x0FFF) | (((self.first_counter >> (4 * i)) & 0xF) << 12)
            for i, d in enumerate(self.headings_decideg)
        )
        return struct.pack("<8H", *words)


def _check_heading_word(value: int) -> int:
    if value >= HEADING_COUNTS_PER_TURN and value != HEADING_INVALID:
        raise ProtocolError(
            ErrorKind.RANGE, f"heading word {value:#05x} is neither 0..3599 nor 0xFFF (invalid)"
        )
    return value


def _heading_to_counts(index: int, heading_deg: float | None) -> int:
    if heading_deg is None:
        return HEADING_INVALID
    value = check_finite(f"headings_deg[{index}]", heading_deg)
    return round(value * _HEADING_COUNTS_PER_DEG) % HEADING_COUNTS_PER_TURN


def _counts_to_heading(counts: int) -> float | None:
    if counts == HEADING_INVALID:
        return None
    return counts / _HEADING_COUNTS_PER_DEG
