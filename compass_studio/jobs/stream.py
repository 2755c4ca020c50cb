"""The `stream` job: stream from one unit for a while and write the recording.

Owns `StreamOptions`, `StreamSummary`, `StopRequest` and `run_stream`: the stream's run
(connect, start, read the session through `device.reader.StreamReader` a few times a second,
periodic `compass_status` reads, stop) and the summary. The link may drop: the session
reconnects on its one schedule until the stream's duration ends; each outage is a `Gap` (a `#
gap:` line in the recording where it happened, its samples counted in `lost` at the configured
rate, listed in the summary), and a stream whose link never came back ends in `JobFailed` with
the recording kept. A `StopRequest` (the CLI's SIGINT, SIGTERM, SIGHUP) ends the stream early:
the file is finalised with `# stopped: SIGNAL at t_s=T` and renamed into place; only a stream
that received nothing leaves no file. `--mode raw` writes a raw sensor recording (physical
units, plus the extra columns `counter` and `heading_deg`: the heading the unit streamed for
that sample, empty when invalid or lost; the last few samples whose heading packet never left
the unit are not written), `--mode heading` writes a heading CSV (roll and pitch from the
accelerometer stream when it is on, calibration state, fit error and field from the status
reads). With a site (`location`) both modes add the column `true_heading_deg` (the World
Magnetic Model's declination on the day the stream started, recorded in the metadata with
the site and date; `heading_deg` stays magnetic). The rows go out as they are drained
(`streamsink`: bounded memory) to a temporary file,
handed to the OS every drain and fsynced every `FSYNC_PERIOD_S` on a worker thread (a crash or
power cut loses at most that much), renamed to `--out` when the stream ends; on an error before
anything arrived nothing appears under the output name. Runs on the CLI's one asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

from bleak.exc import BleakError

from compass_studio.device.link import Link, LinkSpec, open_link
from compass_studio.device.reader import StreamReader, StreamSnapshot
from compass_studio.device.session import (
    SessionError,
    SessionState,
    StreamConfig,
    StreamSession,
    StreamStats,
)
from compass_studio.files.recording import (
    RecordingError,
    open_heading_csv_writer,
    open_raw_recording_writer,
)
from compass_studio.files.site import RecordingSite, recording_site
from compass_studio.files.streamsink import (
    Gap,
    HeadingSink,
    RawSink,
    heading_extra_columns,
    roll_pitch_deg,
)
from compass_studio.jobs.common import run_ble, write_failed
from compass_studio.jobs.errors import BadInput, JobFailed
from protocol.control import TiltMode
from protocol.errors import ProtocolError
from protocol.gatt import HEADINGS_PER_PACKET
from protocol.messages import AccelMode, CalibrationState, Status

__all__ = [
    "ACCEL_MODES",
    "LinkNeverCameBack",
    "StopRequest",
    "StreamOptions",
    "StreamSummary",
    "roll_pitch_deg",
    "run_stream",
]

log = logging.getLogger(__name__)

DRAIN_PERIOD_S = 0.25
#: The output's write buffer; it is flushed to the OS at every drain anyway.
OUTPUT_BUFFER_BYTES = 1 << 20
#: The temporary file is fsynced this often while streaming, on a worker thread (no disk wait
#: on the event loop that also runs the BLE callbacks), and once more before the rename.
FSYNC_PERIOD_S = 5.0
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
    tilt: str  # accel | gyro | fused (protocol.TILT_MODE_NAMES)
    duration_s: float
    timeout_s: float
    out: Path
    #: (lat, lon) deg: the site, for `true_heading_deg` and the metadata (None: unknown)
    location: tuple[float, float] | None = None
    #: the unit's buffer refresh while its stream is off (Hz, 0 = off); None: leave it
    refresh_hz: int | None = None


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
    #: the link's outages, in stream time (`lost` includes their samples)
    gaps: tuple[Gap, ...] = ()
    #: the signal that stopped the stream early ("SIGINT", ...), or None
    stopped_by: str | None = None
    #: the stream time of the last sample written (NaN if none)
    last_t_s: float = math.nan
    #: the link was lost and had not come back when the stream's time was over
    link_lost_at_end: bool = False
    #: the unit's serial (from its status) and the file written
    serial: int | None = None
    out: Path | None = None


class StopRequest:
    """Ends a stream early (a signal): `request("SIGTERM")` from the loop's signal handler.

    Before the stream has started (`streaming` False) a request cancels the job's task given
    to `attach` (nothing was received, so nothing is kept)."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self.streaming = False
        self._event: asyncio.Event | None = None
        self._task: asyncio.Task[object] | None = None

    def attach(self, task: asyncio.Task[object]) -> None:
        self._task = task
        self._event = asyncio.Event()

    def request(self, signal_name: str) -> None:
        if self.signal_name is None:
            self.signal_name = signal_name
        if self._event is not None:
            self._event.set()
        if not self.streaming and self._task is not None:
            self._task.cancel()

    async def sleep(self, seconds: float) -> bool:
        """Sleep up to `seconds`; True if a stop was requested."""
        if self.signal_name is not None:
            return True
        if self._event is None:
            await asyncio.sleep(seconds)
            return False
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._event.wait(), seconds)
        return self.signal_name is not None


def _warn_missed(reader: StreamReader) -> None:
    for name, missed in reader.missed.items():
        if missed:
            log.warning("%d %s rows were overwritten before they were saved", missed, name)


class NothingReceived(JobFailed):
    """Raised inside the output's block to discard it: the stream wrote no row."""


class _Output:
    """The output file and its sink: `feed` ring rows, `finish` at the end."""

    def __init__(self, sink: RawSink | HeadingSink) -> None:
        self.sink = sink
        self._last_fsync_s = -math.inf
        self._fsync: asyncio.Future[None] | None = None

    async def persist(self, now_s: float) -> None:
        """Rows so far to the OS; every FSYNC_PERIOD_S to the disk, on a worker thread."""
        self.sink.writer.flush()
        if now_s - self._last_fsync_s < FSYNC_PERIOD_S:
            return
        if self._fsync is not None and not self._fsync.done():
            return
        self._last_fsync_s = now_s
        loop = asyncio.get_running_loop()
        self._fsync = loop.run_in_executor(None, os.fsync, self.sink.writer.fileno())

    async def settle(self) -> None:
        if self._fsync is not None:
            with contextlib.suppress(OSError):
                await self._fsync

    def feed(self, snapshot: StreamSnapshot) -> None:
        if isinstance(self.sink, RawSink):
            self.sink.pull(snapshot.headings, snapshot.raw)
        else:
            self.sink.pull(snapshot.headings, snapshot.accel, snapshot.status)

    def stream_time_s(self, reader: StreamReader, loop_time_s: float) -> float:
        """The stream time of `loop_time_s` on the clock of the stream this file is timed by."""
        stream = "raw" if isinstance(self.sink, RawSink) else "headings"
        return reader.stream_time_s(stream, loop_time_s)

    def finish(self) -> int:
        written = self.sink.finish()
        if self.sink.late_rows:
            log.debug("%d duplicate or out-of-order rows left out", self.sink.late_rows)
        return written


@contextlib.contextmanager
def _open_output(
    options: StreamOptions, metadata: dict[str, object], declination_deg: float | None
) -> Iterator[_Output]:
    """The sink on an atomically written `options.out` (removed again on an exception)."""
    if options.mode == "raw":
        with open_raw_recording_writer(
            options.out,
            # the unit sends gyro counts only when its tilt source uses the gyroscope
            with_gyro=TiltMode.from_label(options.tilt) is not TiltMode.ACCEL,
            extra_columns=RawSink.extra_columns(declination_deg),
            metadata=metadata,
            buffer_bytes=OUTPUT_BUFFER_BYTES,
        ) as raw_writer:
            yield _Output(RawSink(raw_writer, options.rate_hz, declination_deg=declination_deg))
    else:
        with open_heading_csv_writer(
            options.out,
            extra_columns=heading_extra_columns(options.accel),
            metadata=metadata,
            buffer_bytes=OUTPUT_BUFFER_BYTES,
            declination_deg=declination_deg,
        ) as heading_writer:
            yield _Output(HeadingSink(heading_writer, options.rate_hz, options.accel))


async def run_stream(
    spec: LinkSpec, options: StreamOptions, stop: StopRequest | None = None
) -> StreamSummary:
    """Connect, stream for `options.duration_s` (reconnecting when the link drops), stop, write
    `options.out`; the summary. JobFailed: no unit, or the link never came back (the recording
    is kept); a stop request ends the stream early with what was received."""
    stop = stop or StopRequest()
    try:
        summary = await run_ble(_stream(spec, options, stop), spec)
    except NothingReceived:
        if stop.signal_name is not None:
            return _empty_summary(stop.signal_name)
        raise JobFailed(_nothing_received(options)) from None
    except OSError as exc:
        raise write_failed(options.out, exc) from None
    if summary.link_lost_at_end and summary.stopped_by is None:
        lost_after = f" ({summary.gaps[-1].lost} samples lost after them)" if summary.gaps else ""
        raise LinkNeverCameBack(
            summary,
            f"the link was lost at t_s={summary.last_t_s:.3f} and did not come back within the "
            f"stream's {options.duration_s:g} s; {summary.rows_written} rows kept in "
            f"{options.out}{lost_after}",
        )
    return summary


class LinkNeverCameBack(JobFailed):
    """The link was lost and did not come back before the stream's time was over; the
    recording of what arrived is kept and `summary` describes it."""

    def __init__(self, summary: StreamSummary, message: str) -> None:
        super().__init__(message)
        self.summary = summary


def _nothing_received(options: StreamOptions) -> str:
    packet_s = HEADINGS_PER_PACKET / options.rate_hz
    return (
        f"no sample arrived in {options.duration_s:g} s; nothing written to {options.out} "
        f"(the unit sends {HEADINGS_PER_PACKET} headings per packet: {packet_s:.2g} s at "
        f"{options.rate_hz} Hz)"
    )


def _empty_summary(signal_name: str) -> StreamSummary:
    return StreamSummary(
        unit_name="",
        address="",
        received=0,
        lost=0,
        rate_hz=math.nan,
        latency_ms_p50=math.nan,
        latency_ms_p99=math.nan,
        latency_measurable=False,
        reconnects=0,
        rows_written=0,
        stopped_by=signal_name,
    )


async def _stream(spec: LinkSpec, options: StreamOptions, stop: StopRequest) -> StreamSummary:
    async with open_link(spec) as link:
        return await stream_on_link(link, options, stop)


async def stream_on_link(
    link: Link,
    options: StreamOptions,
    stop: StopRequest,
    *,
    out_for_serial: Callable[[int], Path] | None = None,
    connect_lock: asyncio.Lock | None = None,
) -> StreamSummary:
    """The stream of one unit (`options.address`, else the first found) on an open link.

    `out_for_serial`: the output named by the unit's serial (read before the file is opened)
    instead of `options.out`; `connect_lock`: held while connecting (one connection at a time
    on a shared controller). Raises as `run_stream`'s job does (`NothingReceived`, OSError,
    the link's and session's errors); `run_stream` and `stream_all` map them."""
    config = StreamConfig(
        rate_hz=options.rate_hz,
        filter_on=options.filter_on,
        accel=ACCEL_MODES[options.accel],
        raw=options.mode == "raw",
        tilt=TiltMode.from_label(options.tilt),
        refresh_hz=options.refresh_hz,
    )
    capacity_s = max(30.0, 4 * DRAIN_PERIOD_S + 10.0)
    session_link = link if options.address is None else link.for_unit(options.address)
    session = StreamSession(session_link, capacity_s=capacity_s)
    reader = StreamReader(session)
    try:
        async with connect_lock or contextlib.nullcontext():
            unit = await session.connect(options.address, timeout_s=options.timeout_s)
        first_status = await session.read_status()
        if out_for_serial is not None:
            options = replace(options, out=out_for_serial(first_status.serial))
        started = dt.datetime.now(dt.UTC)
        await session.start(config)
        stop.streaming = True
        site = _site(options, started)
        metadata = _metadata(link, unit.name, unit.address, first_status, options, started)
        metadata.update(site.metadata())
        try:
            with _open_output(options, metadata, site.declination_deg) as output:
                result = await _drain_until_done(session, reader, output, options, stop)
        except OSError as exc:  # the BLE calls in there handle their own
            raise write_failed(options.out, exc) from exc
    finally:
        await session.close()

    _warn_missed(reader)
    stats, rows_written, tail_gap, lost_at_end = result
    if session.link_losses and not lost_at_end:
        lost_in_gaps = sum(g.lost for g in output.sink.gaps)
        log.warning(
            "the link dropped %d time(s) and came back: %d samples lost in %d gap(s) "
            "(marked in %s)",
            session.link_losses,
            lost_in_gaps,
            len(output.sink.gaps),
            options.out,
        )
    sink = output.sink
    gaps = tuple(sink.gaps)
    if options.mode == "raw":
        received, lost = stats.raw_received, stats.raw_lost
    else:
        received, lost = stats.received, stats.lost
    return StreamSummary(
        unit_name=unit.name,
        address=unit.address,
        received=received,
        lost=lost + sum(g.lost for g in gaps),
        rate_hz=stats.rate_hz,
        latency_ms_p50=stats.latency_ms_p50,
        latency_ms_p99=stats.latency_ms_p99,
        latency_measurable=stats.latency_measurable,
        reconnects=stats.reconnects,
        rows_written=rows_written,
        gaps=gaps,
        stopped_by=stop.signal_name,
        last_t_s=(tail_gap.start_s - 1.0 / options.rate_hz) if tail_gap else sink.last_t_s,
        link_lost_at_end=lost_at_end,
        serial=first_status.serial,
        out=options.out,
    )


async def _drain_until_done(
    session: StreamSession,
    reader: StreamReader,
    output: _Output,
    options: StreamOptions,
    stop: StopRequest,
) -> tuple[StreamStats, int, Gap | None, bool]:
    """Drain until the duration ends or a stop is requested; stop the unit; finish the file."""
    loop = asyncio.get_running_loop()
    t_end = loop.time() + options.duration_s
    next_status = loop.time() + STATUS_PERIOD_S
    while (now := loop.time()) < t_end:
        if await stop.sleep(min(DRAIN_PERIOD_S, max(0.0, t_end - now))):
            break
        output.feed(reader.read())
        await output.persist(loop.time())
        if loop.time() >= next_status and session.state is SessionState.STREAMING:
            next_status += STATUS_PERIOD_S
            await _read_status_quietly(session)
    end_loop_s = min(loop.time(), t_end)
    lost_at_end = _link_down(session)
    await session.stop_reconnecting()  # the stream's time is over: no more tries
    if session.state is SessionState.STREAMING:
        await _stop_quietly(session)
        await asyncio.sleep(SETTLE_S)
        await _read_status_quietly(session)
    output.feed(reader.read(final=True))
    stats = session.stats()
    rows_written = output.finish()
    if rows_written == 0:
        raise NothingReceived("nothing received")
    end_s = output.stream_time_s(reader, end_loop_s)
    tail_gap = output.sink.close_gap(end_s) if lost_at_end else None
    if stop.signal_name is not None:
        output.sink.writer.comment(
            f"stopped: {stop.signal_name} at t_s={_last_t(output, tail_gap):.6f}"
        )
    await output.settle()
    return stats, rows_written, tail_gap, lost_at_end


def _last_t(output: _Output, tail_gap: Gap | None) -> float:
    return tail_gap.end_s if tail_gap is not None else output.sink.last_t_s


def _link_down(session: StreamSession) -> bool:
    """The link was lost and has not come back."""
    return bool(session.outages) and session.outages[-1][1] is None


async def _stop_quietly(session: StreamSession) -> None:
    try:
        await session.stop()
    except (BleakError, TimeoutError, OSError) as exc:
        log.warning("stop failed (the recording is kept): %s", exc)
    except asyncio.CancelledError:
        _reraise_if_cancelled()
        log.warning("stop failed: the link went away (the recording is kept)")


def _reraise_if_cancelled() -> None:
    """Inside `except CancelledError`: re-raise when this task itself is being cancelled; a
    CancelledError from a GATT call the link dropped under us is only a failed call."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


async def _read_status_quietly(session: StreamSession) -> Status | None:
    try:
        return await session.read_status()
    except (BleakError, TimeoutError, OSError, SessionError, ProtocolError) as exc:
        log.warning("status read failed: %s", exc)  # a status read never ends the stream
    except asyncio.CancelledError:
        _reraise_if_cancelled()
        log.warning("status read failed: the link went away")
    return None


def _site(options: StreamOptions, started: dt.datetime) -> RecordingSite:
    """The stream's site on the day it started (its declination when the site is known)."""
    try:
        return recording_site(
            options.out, {"start_time": started.isoformat()}, location=options.location
        )
    except RecordingError as exc:
        raise BadInput(f"--location: {exc.problem}") from None


def _metadata(
    link: Link,
    name: str,
    address: str,
    status: Status,
    options: StreamOptions,
    started: dt.datetime,
) -> dict[str, object]:
    firmware = status.firmware_text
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
