"""StreamSession against the emulated unit over the in-process Bumble link (through bleak)."""

from __future__ import annotations

import asyncio
import itertools

import numpy as np
import pytest

from compass_studio.device.link import LinkError, LinkSpec, open_link
from compass_studio.device.session import (
    HEADING_FIELDS,
    RAW_FIELDS,
    SessionState,
    StreamConfig,
    StreamSession,
    reconnect_delays_s,
)
from protocol.gatt import REFRESH_DEFAULT_HZ
from protocol.messages import AccelMode, Refresh
from protocol.scales import ACCEL_G_PER_COUNT


async def test_scan_finds_the_emulated_unit() -> None:
    async with open_link(LinkSpec(sim=True)) as link:
        units = await link.scan(timeout_s=0.5)
    print("scan:", units)
    assert [u.name for u in units] == ["Oloni-0A11"]
    assert units[0].address


async def test_stream_heading_raw_accel_no_loss() -> None:
    rate = 100
    async with (
        open_link(LinkSpec(sim=True, scenario="figure-eight")) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        unit = await session.connect(timeout_s=5)
        assert unit.name == "Oloni-0A11"
        status = await session.read_status()
        await session.start(StreamConfig(rate_hz=rate, raw=True, accel=AccelMode.MPS2))
        assert session.state is SessionState.STREAMING
        await asyncio.sleep(1.5)
        await session.stop()
        await asyncio.sleep(0.1)
        stats = session.stats()
        heads = session.headings.latest()
        raw = session.raw.latest()
        acc = session.accel.latest()
    print(
        f"session 1.5 s at {rate} Hz: received {stats.received}, lost {stats.lost}, "
        f"rate {stats.rate_hz:.1f} Hz, latency p50 {stats.latency_ms_p50:.2f} ms "
        f"p99 {stats.latency_ms_p99:.2f} ms, raw {stats.raw_received}, accel {stats.accel_received}"
    )
    assert status.serial & 0xFFFF == 0x0A11
    assert 100 <= stats.received <= 180
    assert stats.received % 8 == 0
    assert stats.lost == 0 and stats.raw_lost == 0 and stats.accel_lost == 0
    # rate_hz and latency come from arrival times on this loop: loose bounds that a busy machine
    # meets and a wrong rate (the next one a user would pick) or a queueing link does not
    assert 0.7 * rate < stats.rate_hz < 1.3 * rate
    assert stats.latency_measurable
    assert 0.0 <= stats.latency_ms_p50 <= stats.latency_ms_p99 and stats.latency_ms_p50 < 1000.0
    # counters consecutive from 0 in every stream
    counter = HEADING_FIELDS.index("counter")
    assert np.array_equal(heads[:, counter], np.arange(heads.shape[0]))
    assert np.array_equal(raw[:, RAW_FIELDS.index("counter")], np.arange(raw.shape[0]))
    assert raw.shape[0] >= stats.received - 8
    # raw records carry real counts: the board's hard iron makes |B| large; gravity ~1024 counts
    accel_counts = raw[:, 5:8]
    g = np.linalg.norm(accel_counts, axis=1) * ACCEL_G_PER_COUNT
    assert np.all((g > 0.6) & (g < 1.7))
    accel_mps2 = np.linalg.norm(acc[:, 2:5], axis=1)
    assert np.median(accel_mps2) == pytest.approx(9.8, abs=1.5)
    assert np.isnan(raw[:, 8:11]).all()  # gyro tilt off: gyro not measured


async def test_reconnect_after_dropped_connection() -> None:
    async with (
        open_link(LinkSpec(sim=True)) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=50))
        await asyncio.sleep(0.5)
        before = session.stats().received
        assert link.emulated.faults.drop_connection()
        await asyncio.sleep(0.3)
        await session.wait_reconnected()
        assert session.state is SessionState.STREAMING
        await asyncio.sleep(0.6)
        stats = session.stats()
    print(f"reconnect: received {before} before, {stats.received} total, {stats.reconnects} rec.")
    assert stats.reconnects == 1
    assert stats.received > before + 16
    assert session.run == 2
    assert session.link_losses == 1
    assert len(session.outages) == 1 and session.outages[0][1] is not None


def test_reconnect_schedule_backs_off_to_two_seconds() -> None:
    delays = list(itertools.islice(reconnect_delays_s(), 6))
    assert delays == [0.5, 1.0, 2.0, 2.0, 2.0, 2.0]


async def test_stop_reconnecting_leaves_the_session_idle() -> None:
    async with (
        open_link(LinkSpec(sim=True)) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=50))
        assert link.emulated.faults.drop_connection()
        for _ in range(100):
            if session.reconnecting:
                break
            await asyncio.sleep(0.01)
        assert session.state is SessionState.RECONNECTING
        assert session.next_reconnect_s is not None  # the first try waits 0.5 s
        await session.stop_reconnecting()
        assert session.state is SessionState.IDLE
        assert not session.reconnecting
        assert session.reconnects == 0 and session.link_losses == 1


async def test_no_unit_at_address() -> None:
    async with open_link(LinkSpec(sim=True)) as link:
        session = StreamSession(link)
        with pytest.raises(LinkError, match=r"unit 11:22:33:44:55:66 found within 0\.5 s"):
            await session.connect("11:22:33:44:55:66", timeout_s=0.5)
        await session.close()


async def test_buffer_refresh_is_written_at_start_only_when_asked() -> None:
    """compass_refresh is the unit's (reset at power-up): a start leaves it unless the config
    names a rate, and then writes it (read back over the link)."""
    async with (
        open_link(LinkSpec(sim=True)) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=50))
        assert await session.compass.read_refresh() == Refresh(REFRESH_DEFAULT_HZ)
        await session.start(StreamConfig(rate_hz=50, refresh_hz=0))
        assert await session.compass.read_refresh() == Refresh(0)
        await session.start(StreamConfig(rate_hz=50))
        assert await session.compass.read_refresh() == Refresh(0)
        await session.start(StreamConfig(rate_hz=50, refresh_hz=2))
        await session.stop()
        assert await session.compass.read_refresh() == Refresh(2)
    with pytest.raises(ValueError, match=r"0\.\.10"):
        StreamConfig(rate_hz=50, refresh_hz=11)


async def test_reconfigure_rate_while_streaming_starts_a_new_run() -> None:
    async with (
        open_link(LinkSpec(sim=True)) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=50))
        await asyncio.sleep(0.6)
        await session.reconfigure(StreamConfig(rate_hz=100, raw=True))
        await asyncio.sleep(0.8)
        await session.stop()
        await asyncio.sleep(0.05)
        stats = session.stats()
        heads = session.headings.latest()
        raw = session.raw.latest()
        status = await session.read_status()
    runs = heads[:, HEADING_FIELDS.index("run")]
    counters = heads[:, HEADING_FIELDS.index("counter")]
    second = runs == 2
    print(
        f"reconfigure 50 -> 100 Hz: {int((~second).sum())} + {int(second.sum())} headings, "
        f"raw {raw.shape[0]}, lost {stats.lost}"
    )
    assert set(np.unique(runs)) == {1.0, 2.0}
    assert status.rate_hz == 100
    assert np.array_equal(counters[second], np.arange(second.sum()))  # counter restarted at 0
    assert 50 <= second.sum() <= 100
    assert stats.lost == 0
    assert raw.shape[0] >= second.sum() - 8
    assert np.all(raw[:, RAW_FIELDS.index("run")] == 2)


async def test_restart_at_a_new_rate_with_new_streams_loses_nothing() -> None:
    """A rate change that also switches accel and raw on: every stream of the new run starts at
    counter 0, nothing counts as lost, and rate_hz is the new run's rate (not an average)."""
    async with (
        open_link(LinkSpec(sim=True, link_interval_ms=7.5)) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=50))
        await asyncio.sleep(1.0)
        before = session.stats()
        await session.reconfigure(StreamConfig(rate_hz=100, raw=True, accel=AccelMode.DEGREES))
        await asyncio.sleep(1.2)
        stats = session.stats()
        await session.stop()
        acc = session.accel.latest()
        raw = session.raw.latest()
        heads = session.headings.latest()
    print(f"restart 50 -> 100 Hz with raw + accel on: before {before}; after {stats}")
    run = session.run
    assert run == 2
    for rows, col in ((heads, 1), (raw, 1), (acc, 1)):
        this_run = rows[rows[:, 0] == run]
        assert this_run.shape[0] > 80
        assert np.array_equal(this_run[:, col], np.arange(this_run.shape[0]))  # from 0, no gap
    assert stats.lost == 0 and stats.raw_lost == 0 and stats.accel_lost == 0
    assert 35 < before.rate_hz < 65
    assert 80 < stats.rate_hz < 130  # the current run's rate: over both runs it would be 77


async def test_lost_notifications_are_counted() -> None:
    async with (
        open_link(LinkSpec(sim=True)) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=200, raw=True))
        await asyncio.sleep(0.3)
        link.emulated.faults.lose_notifications(0.2)
        await asyncio.sleep(1.0)
        link.emulated.faults.clear()
        await asyncio.sleep(0.3)
        await session.stop()
        await asyncio.sleep(0.05)
        stats = session.stats()
        heads = session.headings.latest()
    counters = heads[:, HEADING_FIELDS.index("counter")]
    produced = int(counters.max()) + 1  # samples 0 .. the last one received
    print(
        f"20 % notification loss for 1 s at 200 Hz: received {stats.received}, lost {stats.lost}, "
        f"raw lost {stats.raw_lost}"
    )
    assert stats.lost > 0 and stats.raw_lost > 0
    # loss by sequence numbers accounts for every sample exactly
    assert stats.received + stats.lost == produced
    assert stats.received == heads.shape[0]
    assert stats.bad_packets == 0


def test_production_clock_window_is_bounded_and_keeps_reproduced_counters() -> None:
    """The latency side channel keeps the last `keep` packets; a counter produced again (a new
    run restarts the counters) survives the eviction of its older entry."""
    from types import SimpleNamespace

    from firmware_sim.side_channel import ProductionTimes
    from protocol.gatt import COMPASS_DATA, COMPASS_RAW

    clock = ProductionTimes(keep=4)

    def note(counter: int, produced_s: float, char: object = COMPASS_DATA) -> None:
        clock.on_notification(
            SimpleNamespace(characteristic=char, sample_counter=counter, produced_s=produced_s)
        )

    for i in range(4):
        note(8 * i, 1.0 + i)  # run 1: counters 0, 8, 16, 24
    note(0, 10.0)  # run 2 restarts at 0: window is now 8, 16, 24, 0(new)
    note(999, 11.0, COMPASS_RAW)  # other characteristics are ignored
    assert clock.produced_s(0) == 10.0  # the eviction of the old 0 did not remove the new one
    for i in range(1, 4):
        note(8 * i, 10.0 + i)  # run 2 continues: every run-1 entry has left the window
    assert [clock.produced_s(8 * i) for i in range(4)] == [10.0, 11.0, 12.0, 13.0]
    note(32, 14.0)
    assert clock.produced_s(0) is None  # evicted: the window holds 4 packets
    assert clock.produced_s(999) is None
    assert len(clock._times) == 4
