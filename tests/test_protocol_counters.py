"""CounterTracker: every lost sample counted, 16-bit unwrap, 32-bit wrap, restarts; gatt facts."""

from __future__ import annotations

import random
import uuid
from collections.abc import Iterator

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import (
    CHARACTERISTICS,
    SERVICE_UUID,
    CounterTracker,
    HeadingPacket,
    ProtocolError,
    RawFrame,
    RawRecord,
    characteristic_by_uuid,
)
from protocol.gatt import Property


def stream(
    rng: random.Random, start: int, n_packets: int, size: int, p_loss: float
) -> Iterator[tuple[int, int, int]]:
    """Yield (first_counter, n, lost_before) for a stream with random packet loss."""
    counter = start
    lost = 0
    for _ in range(n_packets):
        if rng.random() < p_loss:
            lost += size
        else:
            yield counter, size, lost
            lost = 0
        counter += size


@given(st.integers(0, 2**32 - 1), st.integers(1, 13), st.floats(0.0, 0.5), st.integers(0, 2**16))
def test_counts_every_lost_sample_32(start: int, size: int, p_loss: float, seed: int) -> None:
    rng = random.Random(seed)
    tracker = CounterTracker(32)
    first = True
    total_lost = 0
    for counter, n, lost_before in stream(rng, start, 200, size, p_loss):
        got = tracker.feed(counter & 0xFFFFFFFF, n)
        assert got == (0 if first else lost_before)
        total_lost += got
        first = False
    assert tracker.lost == total_lost
    assert tracker.restarts == 0


@given(st.integers(0, 2**20), st.integers(1, 13), st.floats(0.0, 0.5), st.integers(0, 2**16))
def test_counts_every_lost_sample_16(start: int, size: int, p_loss: float, seed: int) -> None:
    rng = random.Random(seed)
    tracker = CounterTracker(16)
    first = True
    full_counters = []
    base = 0  # high bits of the first packet's counter: the tracker cannot know them
    for counter, n, lost_before in stream(rng, start, 300, size, p_loss):
        got = tracker.feed(counter & 0xFFFF, n)
        assert got == (0 if first else lost_before)
        if first:
            base = counter & ~0xFFFF
        assert tracker.last_counter is not None
        full_counters.append(tracker.last_counter - (counter - base))
        first = False
    assert set(full_counters) <= {0}  # unwrapped consistently past every 65536 boundary


def test_expect_start_counts_samples_before_the_first_packet() -> None:
    tracker = CounterTracker(32, expect_start=True)
    assert tracker.feed(16, 8) == 16
    assert tracker.feed(24, 8) == 0
    assert tracker.received == 16 and tracker.lost == 16


def test_wrap_at_2_32() -> None:
    tracker = CounterTracker(32)
    tracker.feed(0xFFFFFFF0, 8)
    assert tracker.feed(0xFFFFFFF8, 8) == 0
    assert tracker.feed(0x00000000, 8) == 0  # wrapped, no loss
    assert tracker.feed(0x00000010, 8) == 8
    assert tracker.restarts == 0


def test_restart_after_rate_change_detected() -> None:
    tracker = CounterTracker(32)
    for c in range(1000, 1100, 8):
        tracker.feed(c, 8)
    assert tracker.feed(8, 8) == 8  # unit restarted at 0; packet 0..7 was lost
    assert tracker.restarts == 1
    assert tracker.feed(16, 8) == 0


def test_explicit_restart() -> None:
    tracker = CounterTracker(16)
    tracker.feed(500, 1)
    tracker.restart()
    assert tracker.feed(0, 1) == 0
    assert tracker.feed(3, 1) == 2
    assert tracker.restarts == 0


def test_anchor_resolves_long_raw_outage() -> None:
    tracker = CounterTracker(16)
    tracker.feed(100, 1)
    full = 100 + 1 + 50_000  # 50,000 samples lost: ambiguous in 16 bits alone
    tracker.anchor(full - 3)  # the heading stream says where the unit is
    assert tracker.feed(full & 0xFFFF, 1) == 50_000
    assert tracker.last_counter == full


def test_anchor_unwraps_first_raw_frame() -> None:
    tracker = CounterTracker(16)
    tracker.anchor(0x0003FFF8)  # heading packet counter
    tracker.feed(0x0001, 1)  # raw counter low bits just after the 16-bit wrap
    assert tracker.last_counter == 0x00040001


def test_with_real_packets() -> None:
    heading = CounterTracker(32)
    raw = CounterTracker(16)
    rec = RawRecord((1, 2, 3), (4, 5, 6))
    for k in range(0, 80, 8):
        if k == 40:
            continue  # one lost heading packet
        pkt = HeadingPacket.from_bytes(bytes(HeadingPacket(k + 65530, (None,) * 8)))
        heading.feed(pkt.first_counter, 8)
    for k in range(65530, 65600):
        if k in (65535, 65536):
            continue
        raw.anchor(k)
        frame = RawFrame.from_bytes(bytes(RawFrame(k & 0xFFFF, (rec,))))
        raw.feed(frame.first_counter_lo, len(frame.records))
    assert heading.lost == 8 and raw.lost == 2
    assert raw.last_counter == 65599


def test_bad_input() -> None:
    with pytest.raises(ProtocolError):
        CounterTracker(8)
    with pytest.raises(ProtocolError):
        CounterTracker(16).feed(65536, 1)
    with pytest.raises(ProtocolError):
        CounterTracker(32).feed(0, 0)


def test_gatt_table() -> None:
    uuids = [SERVICE_UUID, *(c.uuid for c in CHARACTERISTICS)]
    assert len(set(uuids)) == 11
    for u in uuids:
        parsed = uuid.UUID(u)
        assert str(parsed) == u and parsed.version == 4  # random 128-bit UUIDs
    names = [c.name for c in CHARACTERISTICS]
    assert names == [
        "compass_data",
        "compass_ctrl",
        "compass_interval",
        "compass_raw",
        "compass_accel",
        "compass_calibration",
        "compass_status",
        "compass_command",
        "compass_refresh",
        "compass_inertial_calibration",
    ]
    for c in CHARACTERISTICS:
        assert characteristic_by_uuid(c.uuid.upper()) is c
        assert c.property_names
        if Property.NOTIFY in c.properties:
            assert c.min_length <= 20  # every notification fits ATT_MTU 23
    assert characteristic_by_uuid(CHARACTERISTICS[1].uuid).property_names == (
        "read",
        "write",
        "write-without-response",
    )
