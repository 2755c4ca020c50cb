"""The `stream` job: stream from one unit for a while and write the recording.

Owns the stream's run (connect, start, drain the session's rings a few times a second, periodic
`compass_status` reads, stop) and the summary. `--mode raw` writes a raw sensor recording
(physical units, plus the extra columns `counter` and `heading_deg`: the heading the unit
streamed for that sample, empty when invalid or lost; the last few samples whose heading packet
never left the unit are not written), `--mode heading` writes a heading CSV (roll and pitch from
the accelerometer stream when it is on, calibration state, fit error and field from the status
reads). The rows go out as they are drained (`streamsink`: bounded memory) to a temporary file
(buffered: `OUTPUT_BUFFER_BYTES`; fsynced once, after the stream stopped) that is renamed to
`--out` only when the stream ended normally; on an error nothing appears under the output name.
Runs on the CLI's one asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from bleak.exc import BleakError

from compass_studio.link import Link, LinkSpec, open_link
from compass_studio.recording import open_heading_csv_writer, open_raw_recording_writer
from compass_studio.ringbuffer import RingBuffer
from compass_studio.session import SessionState, StreamConfig, StreamSession
from compass_studio.streamsink import (
    HeadingSink,
    RawSink,
    heading_extra_columns,
    roll_pitch_deg,
)
from protocol.gatt import HEADINGS_PER_PACKET
from protocol.messages import AccelMode, CalibrationState, Status

__all__ = ["ACCEL_MODES", "StreamOptions", "StreamSummary", "roll_pitch_deg", "run_stream"]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

DRAIN_PERIOD_S = 0.25
#: The output's write buffer: rows reach the OS every this many bytes (about 45 s of raw rows at
#: 200 Hz), and the one fsync comes at the end, after the stream stopped, before the rename. No
#: disk wait per drain on the event loop that also runs the BLE callbacks.
OUTPUT_BUFFER_BYTES = 1 << 20
STATUS_PERIOD_S = 1.0
#: After stop, wait this long for notifications still in flight.
SETTLE_S = 0.15

ACCEL_MODES = {"off": AccelMode.OFF, "mps2": AccelMode.MPS2, "deg": AccelMode.DEGREES}
CALIBRATION_NAMES = {
    CalibrationState.NONE: "none",
    CalibrationState.RUNTIME: "runtime",
    CalibrationState.STORED: "stored",
    CalibrationState.STORED_AND_RUNTIME: "stored+runtime",
}


@dataclass(frozen=True)
class StreamOptions:
    address: str | None
    rate_hz: int
    filter_on: bool
    accel: str  # off | mps2 | deg
    mode: str  # heading | raw
    tilt: str  # accel | gyro
    duration_s: float
    timeout_s: float
    out: Path


@dataclass(frozen=True)
class StreamSummary:
    unit_name: str
    address: str
    received: int
    lost: int
    rate_hz: float
    latency_ms_p50: float
    latency_ms_p99: float
    latency_measurable: bool
    reconnects: int
    rows_written: int


class _Drain:
    """Takes every new row of a ring exactly once (counts the rows it missed)."""

    def __init__(self, name: str, ring: RingBuffer) -> None:
        self.name = name
        self.ring = ring
        self.cursor = 0
        self.missed = 0

    def pull(self) -> FloatArray:
        rows, missed = self.ring.since(self.cursor)
        self.cursor = self.ring.total
        self.missed += missed
        return rows


class _Rings:
    """The session's four rings, drained together."""

    def __init__(self, session: StreamSession) -> None:
        self.drains = {
            name: _Drain(name, getattr(session, name))
            for name in ("headings", "raw", "accel", "status")
        }

    def pull(self) -> dict[str, FloatArray]:
        return {name: drain.pull() for name, drain in self.drains.items()}

    def warn_missed(self) -> None:
        for name, drain in self.drains.items():
            if drain.missed:
                log.warning(
                    "%d %s rows were overwritten before they were saved", drain.missed, name
                )


class _Output:
    """The output file and its sink: `feed` ring rows, `finish` at the normal end."""

    def __init__(self, sink: RawSink | HeadingSink) -> None:
        self.sink = sink

    def feed(self, rows: dict[str, FloatArray]) -> None:
        if isinstance(self.sink, RawSink):
            self.sink.pull(rows["headings"], rows["raw"])
        else:
            self.sink.pull(rows["headings"], rows["accel"], rows["status"])

    def finish(self) -> int:
        written = self.sink.finish()
        if self.sink.late_rows:
            log.debug("%d duplicate or out-of-order rows left out", self.sink.late_rows)
        return written


@contextlib.contextmanager
def _open_output(options: StreamOptions, metadata: dict[str, object]) -> Iterator[_Output]:
    """The sink on an atomically written `options.out` (removed again on an exception)."""
    if options.mode == "raw":
        with open_raw_recording_writer(
            options.out,
            with_gyro=options.tilt == "gyro",  # the unit sends gyro counts with gyro tilt only
            extra_columns=RawSink.EXTRA_COLUMNS,
            metadata=metadata,
            buffer_bytes=OUTPUT_BUFFER_BYTES,
        ) as raw_writer:
            yield _Output(RawSink(raw_writer, options.rate_hz))
    else:
        with open_heading_csv_writer(
            options.out,
            extra_columns=heading_extra_columns(options.accel),
            metadata=metadata,
            buffer_bytes=OUTPUT_BUFFER_BYTES,
        ) as heading_writer:
            yield _Output(HeadingSink(heading_writer, options.rate_hz, options.accel))


async def run_stream(spec: LinkSpec, options: StreamOptions) -> StreamSummary:
    """Connect, stream for `options.duration_s`, stop, write `options.out`; the summary."""
    config = StreamConfig(
        rate_hz=options.rate_hz,
        filter_on=options.filter_on,
        accel=ACCEL_MODES[options.accel],
        raw=options.mode == "raw",
        gyro_tilt=options.tilt == "gyro",
    )
    capacity_s = max(30.0, 4 * DRAIN_PERIOD_S + 10.0)
    async with open_link(spec) as link:
        session = StreamSession(link, capacity_s=capacity_s)
        rings = _Rings(session)
        try:
            unit = await session.connect(options.address, timeout_s=options.timeout_s)
            first_status = await session.read_status()
            started = dt.datetime.now(dt.UTC)
            await session.start(config)
            metadata = _metadata(link, unit.name, unit.address, first_status, options, started)
            with _open_output(options, metadata) as output:
                loop = asyncio.get_running_loop()
                t_end = loop.time() + options.duration_s
                next_status = loop.time() + STATUS_PERIOD_S
                while (now := loop.time()) < t_end:
                    await asyncio.sleep(min(DRAIN_PERIOD_S, max(0.0, t_end - now)))
                    output.feed(rings.pull())
                    if loop.time() >= next_status and session.state is SessionState.STREAMING:
                        next_status += STATUS_PERIOD_S
                        await _read_status_quietly(session)
                await session.wait_reconnected()
                if session.state is SessionState.STREAMING:
                    try:
                        await session.stop()
                    except (BleakError, TimeoutError, OSError) as exc:
                        log.warning("stop failed (the recording is kept): %s", exc)
                    await asyncio.sleep(SETTLE_S)
                    await _read_status_quietly(session)
                output.feed(rings.pull())
                stats = session.stats()
                rows_written = output.finish()
        finally:
            await session.close()

    rings.warn_missed()
    if stats.received == 0:
        log.warning(
            "no heading packet arrived: the unit sends 8 headings per packet (%.1f s at %d Hz)",
            HEADINGS_PER_PACKET / options.rate_hz,
            options.rate_hz,
        )
    if options.mode == "raw":
        received, lost = stats.raw_received, stats.raw_lost
    else:
        received, lost = stats.received, stats.lost
    return StreamSummary(
        unit_name=unit.name,
        address=unit.address,
        received=received,
        lost=lost,
        rate_hz=stats.rate_hz,
        latency_ms_p50=stats.latency_ms_p50,
        latency_ms_p99=stats.latency_ms_p99,
        latency_measurable=stats.latency_measurable,
        reconnects=stats.reconnects,
        rows_written=rows_written,
    )


async def _read_status_quietly(session: StreamSession) -> Status | None:
    try:
        return await session.read_status()
    except Exception as exc:  # a status read must never end the stream
        log.warning("status read failed: %s", exc)
        return None


def _metadata(
    link: Link,
    name: str,
    address: str,
    status: Status,
    options: StreamOptions,
    started: dt.datetime,
) -> dict[str, object]:
    firmware = ".".join(str(v) for v in status.firmware_version)
    return {
        "source": f"compass-studio stream, {link.spec.description}",
        "unit": name,
        "address": address,
        "serial": f"0x{status.serial:08X}",
        "firmware": firmware,
        "rate": options.rate_hz,
        "filter": "on" if options.filter_on else "off",
        "tilt": options.tilt,
        "accel": options.accel,
        "mode": options.mode,
        "calibration": CALIBRATION_NAMES.get(status.calibration_state, "unknown"),
        "location": "unknown",
        "start_time": started.isoformat(timespec="milliseconds"),
    }
