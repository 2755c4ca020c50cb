"""The `calibrate --all` job: every unit of a tray at once through one adapter.

Owns `CalibrateAllOptions`, `UnitResult`, `CalibrateAllSummary`, `run_calibrate_all`,
`unit_json()` and `batch_json()`. One link (one adapter or virtual controller), one
`StreamSession` (one bleak client) per unit, all on the CLI's one asyncio loop: the units are
found by one scan (`tray.find_tray`), connected one after another, then each streams raw at
`rate_hz` for `duration_s` into its own `LiveCalibrator` (its refits on its own worker thread),
gets its final report, is written to (`--write`: write, read back, compare, commit, as the
single-unit `calibrate`) when accepted, and is stored as a record carrying the station,
operator and batch. `on_unit` is called on the loop as each unit finishes, with its result.
`calibrate_tray` does the same on a link the caller holds open (the studio's batch), and
`on_run` hands the caller each unit's `UnitRun` (its session and calibrator, live) as it starts.

A unit that cannot be reached, refuses the stream, or whose link is down when its time is over
is one result with an `error` (the others go on). Outcomes: the summary when every unit was
reported; `tray.NoUnitFinished` (exit 1) when none finished; `RecordsNotStored` (exit 1) when a
record could not be stored (every result is still reported); `JobFailed` when the link
itself failed or no unit was found; `BadInput` for bad input.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from bleak.exc import BleakError

from compass_studio.calibration import ExpectedField, expected_field
from compass_studio.calibration.live import LiveCalibrator
from compass_studio.device.link import FoundUnit, Link, LinkError, LinkSpec, open_link
from compass_studio.device.livedata import RawFeed
from compass_studio.device.session import (
    SessionError,
    SessionState,
    StreamConfig,
    StreamSession,
)
from compass_studio.files import records
from compass_studio.jobs.calibrate import (
    FEED_CHUNK_S,
    CalibrateSummary,
    final_report,
    summary_json,
)
from compass_studio.jobs.common import check_rate, run_ble
from compass_studio.jobs.errors import JobFailed
from compass_studio.jobs.records import open_store
from compass_studio.jobs.tray import NoUnitFinished, check_label, find_tray, new_batch_id
from protocol import Status
from protocol.errors import ProtocolError
from protocol.scales import MAG_SATURATION_UT

__all__ = [
    "CalibrateAllOptions",
    "CalibrateAllSummary",
    "NoUnitFinished",
    "RecordsNotStored",
    "UnitResult",
    "UnitRun",
    "batch_json",
    "calibrate_tray",
    "check_options",
    "run_calibrate_all",
    "unit_json",
]

log = logging.getLogger(__name__)

#: After the stop, wait this long for raw notifications still in flight.
_SETTLE_S = 0.05
#: Stream time between one unit's refits. Nobody watches a batch's fits live, and K
#: calibrators refitting every 0.25 s hold the GIL long enough to starve the loop that carries
#: K streams (the emulated units, in-process, too); the final report refits every sample
#: anyway (the scatter sums), and the refits in between only steer the sample selector.
BATCH_REFIT_INTERVAL_S = 5.0
_VERDICTS = ("good", "acceptable", "poor", "refused")
#: What a unit's run may raise when the unit (not the job) fails.
#: what ends one unit's run (its line gets `error`); the others go on
_UNIT_FAILURES = (
    SessionError,
    LinkError,
    BleakError,
    TimeoutError,
    OSError,
    ProtocolError,
    JobFailed,
)


@dataclass(frozen=True)
class CalibrateAllOptions:
    link: LinkSpec
    #: how many units to wait for (the emulator's `--units K`); None: whatever one scan sees
    expected_units: int | None = None
    rate_hz: int = 50
    duration_s: float = 30.0
    timeout_s: float = 10.0
    location: tuple[float, float] | None = None  # (lat, lon) deg
    write: bool = False
    records_url: str | None = None  # None: COMPASS_STUDIO_RECORDS_URL, else local SQLite
    station: str | None = None
    operator: str | None = None
    batch: str | None = None  # None: `tray.new_batch_id()`


@dataclass(frozen=True)
class UnitResult:
    """One unit's outcome: `summary` when it finished, else `error` (why it dropped out)."""

    address: str
    name: str
    serial: int | None = None
    summary: CalibrateSummary | None = None
    received: int = 0  # raw samples
    lost: int = 0
    error: str | None = None
    record_error: str | None = None


@dataclass(frozen=True)
class CalibrateAllSummary:
    batch: str
    units: tuple[UnitResult, ...]

    def count(self, verdict: str) -> int:
        return sum(1 for u in self.units if u.summary and u.summary.report.verdict.value == verdict)

    @property
    def written(self) -> int:
        return sum(1 for u in self.units if u.summary is not None and u.summary.written)

    @property
    def failed(self) -> int:
        return sum(1 for u in self.units if u.error is not None)


@dataclass(eq=False)
class UnitRun:
    """One unit's run while it runs, for a live view (loop thread only; the job owns, feeds
    and closes `session` and `calibrator`). `phase`: connecting, streaming, fitting, writing,
    done; `status`: the unit's status read after connecting."""

    found: FoundUnit
    session: StreamSession
    calibrator: LiveCalibrator
    phase: str = "connecting"
    status: Status | None = None


class RecordsNotStored(JobFailed):
    """Every unit was reported, but some records could not be stored."""

    def __init__(self, summary: CalibrateAllSummary) -> None:
        missing = [u for u in summary.units if u.record_error]
        super().__init__(
            f"{len(missing)} calibration record(s) not stored: {missing[0].record_error}"
        )
        self.summary = summary


def unit_json(result: UnitResult) -> dict[str, Any]:
    """A unit's `--json` line: address, serial, the single-unit keys, received, lost."""
    line: dict[str, Any] = {"address": result.address, "serial": result.serial}
    if result.summary is not None:
        line.update(summary_json(result.summary))
    else:
        line["error"] = result.error
    line["received"] = result.received
    line["lost"] = result.lost
    if result.record_error is not None:
        line["record_error"] = result.record_error
    return line


def batch_json(summary: CalibrateAllSummary) -> dict[str, Any]:
    """The last `--json` line."""
    line: dict[str, Any] = {"batch": summary.batch, "units": len(summary.units)}
    line.update({verdict: summary.count(verdict) for verdict in _VERDICTS})
    line["written"] = summary.written
    line["failed"] = summary.failed
    return line


def check_options(options: CalibrateAllOptions) -> CalibrateAllOptions:
    """`options` with its labels checked and a batch name; BadInput when unusable."""
    check_rate(options.rate_hz)
    return replace(
        options,
        station=check_label("--station", options.station),
        operator=check_label("--operator", options.operator),
        batch=check_label("--batch", options.batch) or new_batch_id(),
    )


async def run_calibrate_all(
    options: CalibrateAllOptions, on_unit: Callable[[UnitResult], None] | None = None
) -> CalibrateAllSummary:
    """Calibrate every unit of the tray (see the module docstring for the outcomes)."""
    options = check_options(options)
    store = open_store(options.records_url)  # an unusable store fails before anything runs
    try:
        expected = expected_field(*options.location) if options.location else None
        results = await run_ble(_run(options, expected, store, on_unit), options.link)
    finally:
        store.close()
    assert options.batch is not None
    summary = CalibrateAllSummary(batch=options.batch, units=tuple(results))
    if summary.failed == len(summary.units):
        raise NoUnitFinished(summary)
    if any(u.record_error for u in summary.units):
        raise RecordsNotStored(summary)
    return summary


async def _run(
    options: CalibrateAllOptions,
    expected: ExpectedField | None,
    store: records.RecordStore,
    on_unit: Callable[[UnitResult], None] | None,
) -> list[UnitResult]:
    async with open_link(options.link) as link:
        return await calibrate_tray(link, options, expected, store, on_unit)


async def calibrate_tray(
    link: Link,
    options: CalibrateAllOptions,
    expected: ExpectedField | None,
    store: records.RecordStore,
    on_unit: Callable[[UnitResult], None] | None = None,
    on_run: Callable[[UnitRun], None] | None = None,
) -> list[UnitResult]:
    """Every unit found on the open `link`, calibrated and stored (`options` checked by
    `check_options`); `on_run` gets each unit's live run as it starts."""
    tray = await find_tray(link, expected=options.expected_units, timeout_s=options.timeout_s)
    log.info("%d units: %s", len(tray), ", ".join(u.name for u in tray))
    connect_lock = asyncio.Lock()

    async def one(found: FoundUnit) -> UnitResult:
        result = await _calibrate_unit(link, found, options, expected, connect_lock, on_run)
        result = await _store(result, options, store)
        if on_unit is not None:
            on_unit(result)
        return result

    tasks = [asyncio.ensure_future(one(found)) for found in tray]
    try:
        return list(await asyncio.gather(*tasks))
    except BaseException:
        # gather ends at the first unit that stops: wait for every unit's session to close
        for task in tasks:
            task.cancel()
        await asyncio.wait(tasks)
        raise


async def _calibrate_unit(
    link: Link,
    found: FoundUnit,
    options: CalibrateAllOptions,
    expected: ExpectedField | None,
    connect_lock: asyncio.Lock,
    on_run: Callable[[UnitRun], None] | None = None,
) -> UnitResult:
    from compass_studio.device.writeback import write_calibration

    result = UnitResult(address=found.address, name=found.name)
    calibrator = LiveCalibrator(
        expected=expected,
        saturation_ut=MAG_SATURATION_UT,
        refit_interval_s=BATCH_REFIT_INTERVAL_S,
    )
    session = StreamSession(link.for_unit(found.address), capacity_s=30.0)
    run = UnitRun(found, session, calibrator)
    if on_run is not None:
        on_run(run)
    try:
        async with connect_lock:  # a controller creates one connection at a time
            await session.connect(found.address, timeout_s=options.timeout_s)
        status = run.status = await session.read_status()
        result = replace(result, serial=status.serial)
        await session.start(StreamConfig(rate_hz=options.rate_hz, raw=True))
        run.phase = "streaming"
        feed = RawFeed()  # the studio's and `calibrate`'s feed: the same stream times
        samples = 0
        loop = asyncio.get_running_loop()
        t_end = loop.time() + options.duration_s
        while loop.time() < t_end:
            await asyncio.sleep(min(FEED_CHUNK_S, max(0.0, t_end - loop.time())))
            samples += feed.drain(session, calibrator)
        link_down = bool(session.outages) and session.outages[-1][1] is None
        await session.stop_reconnecting()
        if session.state is SessionState.STREAMING:
            await session.stop()
        await asyncio.sleep(_SETTLE_S)
        samples += feed.drain(session, calibrator, final=True)
        stats = session.stats()
        result = replace(result, received=stats.raw_received, lost=stats.raw_lost)
        if link_down:
            return replace(result, error="the link was lost and had not come back at the end")
        run.phase = "fitting"
        report = await loop.run_in_executor(None, final_report, calibrator)
        summary = CalibrateSummary(
            report=report,
            source=f"{found.name} ({found.address}) on the {link.spec.description}",
            serial=status.serial,
            firmware=status.firmware_text,
            samples=samples,
            write_asked=options.write,
        )
        if options.write and report.accepted and report.fit is not None:
            run.phase = "writing"
            wb = await write_calibration(session.client, report.fit.to_protocol)
            summary = replace(
                summary,
                write_steps=tuple((s.name, s.ok, s.message) for s in wb.steps),
                written=wb.ok,
            )
        return replace(result, summary=summary)
    except _UNIT_FAILURES as exc:
        log.info("%s dropped out", found.name, exc_info=True)
        return replace(result, error=str(exc) or type(exc).__name__)
    except asyncio.CancelledError:
        task = asyncio.current_task()
        if task is not None and task.cancelling():
            raise  # the job itself is being stopped
        # a GATT call the dropped link cancelled under us: this unit only
        return replace(result, error="the link went away in the middle of a GATT call")
    finally:
        run.phase = "done"
        with contextlib.suppress(*_UNIT_FAILURES):
            await session.close()
        calibrator.close()


def _location(options: CalibrateAllOptions) -> tuple[float, float, float] | None:
    return None if options.location is None else (*options.location, 0.1)


async def _store(
    result: UnitResult, options: CalibrateAllOptions, store: records.RecordStore
) -> UnitResult:
    """Store a finished unit's record (on a worker thread: the other units stream on)."""
    summary = result.summary
    if summary is None:
        return result
    record = records.record_from_report(
        summary.report,
        serial=summary.serial,
        firmware=summary.firmware,
        written=summary.written,
        location=_location(options),
        station=options.station,
        operator=options.operator,
        batch=options.batch,
        source=summary.source,
    )
    loop = asyncio.get_running_loop()
    try:
        record_id = await loop.run_in_executor(None, store.add, record)
    except records.RecordStoreError as exc:
        return replace(result, record_error=str(exc))
    return replace(result, summary=replace(summary, record_id=record_id))
