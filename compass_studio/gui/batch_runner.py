"""The studio's batch: every unit of the tray calibrated through the studio's one link, no click
per unit, one of them in focus in the full views.

Owns `BatchSettings` (what the batch panel asks for), `TileState` (what one tile shows, a pure
function of a unit's run and result: `tile_state()`) and `BatchRunner`. The runner is the
`calibrate --all` job run on the studio's open link (`jobs.calibrate_all.calibrate_tray`: one
scan, connections one at a time, a session and a live calibrator per unit, the final report,
the write-back with read-back and commit when accepted and asked for, a record with station,
operator and batch); it keeps each unit's live `UnitRun` so the tiles can poll it and hands the
unit in focus to the controller (`StudioController.focus_batch_unit`), whose views then draw it.
The unit in focus refits often (its views are watched), the others at the job's slow interval.

Threads: the one asyncio loop (the Qt GUI thread). Nothing here draws; the tiles poll.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from PySide6.QtCore import QObject, Signal

from compass_studio.device.link_health import LinkCondition, link_health
from compass_studio.gui.busy import Busy
from compass_studio.jobs.calibrate_all import (
    BATCH_REFIT_INTERVAL_S,
    CalibrateAllOptions,
    CalibrateAllSummary,
    UnitResult,
    UnitRun,
    batch_json,
    calibrate_tray,
    check_options,
)
from compass_studio.jobs.errors import JobError
from compass_studio.jobs.records import open_store

if TYPE_CHECKING:
    from compass_studio.gui.controller import StudioController

log = logging.getLogger(__name__)

#: stream time between refits of the unit in focus (its views are watched)
FOCUS_REFIT_INTERVAL_S = 0.5
#: how long the batch scans for units (with the emulator: until its K units are seen)
BATCH_SCAN_TIMEOUT_S = 10.0
_LINK_WORDS = {
    LinkCondition.LIVE: "live",
    LinkCondition.STALE: "no fresh data",
    LinkCondition.RECONNECTING: "lost: reconnecting",
    LinkCondition.LOST: "lost",
    LinkCondition.IDLE: "connected",
    LinkCondition.NONE: "not connected",
}


@dataclass(frozen=True)
class BatchSettings:
    duration_s: float = 30.0
    rate_hz: int = 50
    write: bool = False  # write each unit once its verdict is good or acceptable
    station: str | None = None
    operator: str | None = None
    batch: str | None = None  # None: the time it started


@dataclass(frozen=True)
class TileState:
    """The texts of one tile."""

    serial: str
    link: str
    rate: str
    coverage: str
    verdict: str
    written: str
    verdict_key: str  # good, acceptable, poor, refused or none (the colour)
    final: bool = False  # the verdict is the final report's (the unit finished)
    error: str = ""


def _serial_text(run: UnitRun | None, result: UnitResult | None, name: str) -> str:
    serial = result.serial if result is not None else None
    if serial is None and run is not None and run.status is not None:
        serial = run.status.serial
    return f"0x{serial:08X}" if serial is not None else name


def _link_text(run: UnitRun | None, result: UnitResult | None, now_s: float) -> str:
    if result is not None:
        if result.error is None:
            return "done"
        lost = run is not None and run.session.link_losses > 0
        return "lost" if lost else "failed"
    if run is None or run.phase == "connecting":
        return "connecting"
    if run.phase in ("fitting", "writing", "done"):
        return run.phase if run.phase != "done" else "finishing"
    return _LINK_WORDS[link_health(run.session, now_s).condition]


def _verdict_texts(run: UnitRun | None, result: UnitResult | None) -> tuple[str, str]:
    if result is not None:
        if result.summary is None:
            return "-", "none"
        verdict = result.summary.report.verdict.value
        return verdict, verdict
    snap = run.calibrator.snapshot if run is not None else None
    if snap is None:
        return "-", "none"
    verdict = snap.report.verdict.value
    return f"so far: {verdict}", verdict


def _written_text(run: UnitRun | None, result: UnitResult | None) -> str:
    summary = result.summary if result is not None else None
    if summary is None:
        return "writing…" if run is not None and run.phase == "writing" else "-"
    if summary.written:
        return "yes"
    return "failed" if summary.write_steps else "no"


def tile_state(
    run: UnitRun | None, result: UnitResult | None, name: str, now_s: float
) -> TileState:
    """What a tile shows for a unit's live run and (once it finished) its result."""
    rate = coverage = "-"
    if run is not None:
        live = link_health(run.session, now_s).condition is LinkCondition.LIVE
        rate_hz = run.session.stats().rate_hz if live and result is None else math.nan
        if math.isfinite(rate_hz):  # only while data flows: a lost unit has no rate
            rate = f"{rate_hz:.0f} Hz"
        snap = run.calibrator.snapshot
        if snap is not None and snap.report.coverage is not None:
            coverage = f"{snap.report.coverage.covered_pct:.0f} %"  # the coverage map's regions
    verdict, key = _verdict_texts(run, result)
    return TileState(
        serial=_serial_text(run, result, name),
        link=_link_text(run, result, now_s),
        rate=rate,
        coverage=coverage,
        verdict=verdict,
        written=_written_text(run, result),
        verdict_key=key,
        final=result is not None,
        error=(result.error or result.record_error or "") if result is not None else "",
    )


class BatchRunner(QObject):
    """One batch at a time through the controller's link (see module docstring)."""

    sig_units_changed = Signal()  # a unit started or finished (the grid re-reads the units)
    sig_focus_changed = Signal(str)  # the address in focus
    sig_finished = Signal(object)  # CalibrateAllSummary | None (failed: see the message)

    def __init__(self, controller: StudioController, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.controller = controller
        #: the units of the running (or last) batch, by address, in the order they started
        self.runs: dict[str, UnitRun] = {}
        self.results: dict[str, UnitResult] = {}
        self.focus_address: str | None = None
        self.batch: str | None = None
        self.summary: CalibrateAllSummary | None = None
        self._task: asyncio.Task[None] | None = None
        #: units are streaming (False again before the batch reports its end)
        self._live = False

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def start(self, settings: BatchSettings) -> asyncio.Task[None] | None:
        """Start a batch (None if one runs); errors become the controller's messages."""
        if self.running:
            return None
        self._task = self.controller.spawn(self._run(settings), "batch")
        return self._task

    def stop(self) -> None:
        """Stop the batch: every unit's stream stops and its connection closes."""
        if self._task is not None:
            self._task.cancel()

    def focus(self, address: str) -> None:
        """Put the unit at `address` in the full views (while the batch runs)."""
        run = self.runs.get(address)
        if run is None or not self._live or address == self.focus_address:
            return
        previous = self.runs.get(self.focus_address or "")
        if previous is not None:
            previous.calibrator.refit_interval_s = BATCH_REFIT_INTERVAL_S
        run.calibrator.refit_interval_s = FOCUS_REFIT_INTERVAL_S
        self.focus_address = address
        self.controller.focus_batch_unit(run.session, run.calibrator, run.status)
        self.sig_focus_changed.emit(address)

    def _options(self, settings: BatchSettings) -> CalibrateAllOptions:
        c = self.controller
        spec = c.options.link_spec(c.scenario)
        return check_options(
            CalibrateAllOptions(
                link=spec,
                expected_units=spec.units if spec.sim else None,
                rate_hz=settings.rate_hz,
                duration_s=settings.duration_s,
                timeout_s=BATCH_SCAN_TIMEOUT_S,
                location=c.site,
                write=settings.write,
                station=settings.station,
                operator=settings.operator,
                batch=settings.batch,
            )
        )

    async def _run(self, settings: BatchSettings) -> None:
        c = self.controller
        try:
            options = self._options(settings)
            store = open_store(None)  # the studio's store (COMPASS_STUDIO_RECORDS_URL or local)
        except JobError as exc:
            c.sig_message.emit("error", f"batch not started: {exc}")
            self.sig_finished.emit(None)
            return
        self.runs, self.results, self.focus_address, self.summary = {}, {}, None, None
        self.batch = options.batch
        self.sig_units_changed.emit()
        c.busy_ops.enter(Busy.BATCH)
        results: list[UnitResult] | None = None
        self._live = True
        try:
            await c.disconnect_unit()  # the batch takes every unit of the link
            link = await c.ensure_link()
            results = await calibrate_tray(
                link, options, c.expected, store, self._on_unit, self._on_run
            )
        finally:
            self._live = False
            self.focus_address = None
            c.focus_batch_unit(None, None, None)
            c.busy_ops.leave(Busy.BATCH)
            c.sig_state_changed.emit(c.state_text())
            store.close()
            if results is None:  # stopped, or the link failed (the message says why)
                self.sig_finished.emit(None)
        assert options.batch is not None
        self.summary = CalibrateAllSummary(batch=options.batch, units=tuple(results))
        self._report(self.summary)
        self.sig_finished.emit(self.summary)

    def poll(self) -> None:
        """On the tiles' clock: the first unit that told its serial goes in focus."""
        if self.focus_address is not None or not self._live:
            return
        for address, run in self.runs.items():
            if run.status is not None and address not in self.results:
                self.focus(address)
                return

    def _report(self, summary: CalibrateAllSummary) -> None:
        line = batch_json(summary)
        text = (
            f"batch {line['batch']}: {line['units']} units, {line['good']} good, "
            f"{line['acceptable']} acceptable, {line['poor']} poor, {line['refused']} refused, "
            f"{line['written']} written, {line['failed']} failed"
        )
        not_stored = [u for u in summary.units if u.record_error]
        if summary.failed or not_stored:
            extra = f"; {len(not_stored)} record(s) not stored" if not_stored else ""
            self.controller.sig_message.emit("error", text + extra)
        else:
            self.controller.sig_message.emit("info", text)

    def _on_run(self, run: UnitRun) -> None:
        self.runs[run.found.address] = run
        run.calibrator.expected = self.controller.expected
        self.sig_units_changed.emit()

    def _on_unit(self, result: UnitResult) -> None:
        self.results[result.address] = result
        run = self.runs.get(result.address)
        if run is not None and result.serial is None and run.status is not None:
            self.results[result.address] = replace(result, serial=run.status.serial)
        self.sig_units_changed.emit()
