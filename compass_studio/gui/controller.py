"""The studio's application model: one link, one unit session, the live calibrator; commands in,
data and signals out (the acconeer pattern: device I/O -> one model -> views).

Owns `StudioController`: the link for the program's lifetime (reopened only when the emulated
unit's motion changes), the `StreamSession`, the `RawFeed` into the `LiveCalibrator`, the latest
interference inspection, the write-back and the calibration export/record, and the
accelerometer and gyroscope calibration (`imu`, an `ImuCalibration` fed from the same raw feed).

Threads: every method runs on the one asyncio loop, which qasync runs on the Qt GUI thread.
BLE notification callbacks (inside `StreamSession`) only append to ring buffers; nothing here
touches a widget. Views pull `session`, `calibrator.snapshot` and `interference` on their
display timer after calling `pump()`. Fits run on the calibrator's worker thread; the
interference inspection runs on the loop's default executor. Answers come back as signals
(`sig_*`) emitted on the GUI thread.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import logging
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from bleak.exc import BleakError
from PySide6.QtCore import QObject, Signal

from compass_studio.calibration import (
    ExpectedField,
    InterferenceReport,
    LiveCalibrator,
    QualityReport,
    inspect_interference,
)
from compass_studio.calibration.interference_log import InterferenceLog
from compass_studio.calibration.wmm import site_field
from compass_studio.device.link import FoundUnit, Link, LinkError, LinkSpec, open_link
from compass_studio.device.livedata import MAG_SATURATION_UT, RawFeed
from compass_studio.device.session import SessionError, SessionState, StreamConfig, StreamSession
from compass_studio.device.writeback import (
    WriteBackReport,
    discard_calibration,
    write_calibration,
    write_inertial_calibration,
)
from compass_studio.files import calfile, records
from compass_studio.gui.busy import Busy, BusyTracker
from compass_studio.gui.imu_calibration import (
    ImuCalibration,
    InertialWriter,
    SensorWriteFn,
    per_sensor_writer,
)
from compass_studio.gui.options import GuiOptions
from compass_studio.gui.qa_export import SessionCalibration, studio_qa_report
from compass_studio.report import UnitIdentity, write_qa_report
from protocol import Calibration, ProtocolError, Status

if TYPE_CHECKING:
    from compass_studio.gui.replay_source import ReplaySource

log = logging.getLogger(__name__)

#: seconds of samples the session rings hold (at the maximum rate): the longest plot window
#: (2 min) and some
SESSION_CAPACITY_S = 130.0
#: window of the live interference inspection (s) and how often it reruns (s)
INTERFERENCE_WINDOW_S = 20.0
INTERFERENCE_PERIOD_S = 1.0
#: raw samples move into the calibrator this often (s): its refits are due on stream time
#: (every 0.25 s), so feeding at every display frame only paid the per-call cost three times
FEED_PERIOD_S = 0.1
STATUS_PERIOD_S = 1.0
#: a status read that takes longer counts as failed (the link is then checked)
STATUS_READ_TIMEOUT_S = 3.0
#: disconnecting (stop the stream, drop the connection) gives up after this long
DISCONNECT_TIMEOUT_S = 1.5
#: closing the studio (disconnect, close the link and the emulator process) takes at most
CLOSE_TIMEOUT_S = 2.5
SCAN_TIMEOUT_S = 2.0
CONNECT_TIMEOUT_S = 10.0

_LINK_ERRORS = (LinkError, SessionError, BleakError, TimeoutError, OSError, ProtocolError)


def _serial_of(text: str) -> int | None:
    """A recording's `# serial:` (0x... or decimal); None when absent or not a number."""
    text = text.strip()
    try:
        return int(text, 0) if text else None
    except ValueError:
        return None


async def _bounded(coro: Coroutine[Any, Any, Any], timeout_s: float, what: str) -> None:
    """Run `coro` for at most `timeout_s`, then give up on it (cancelled, not awaited long).
    The caller is never cancelled itself: a GATT call stuck inside the BLE stack cannot hold
    up a disconnect or the studio's exit."""
    task = asyncio.ensure_future(coro)
    done, _ = await asyncio.wait({task}, timeout=timeout_s)
    if not done:
        log.warning("%s took longer than %g s: given up", what, timeout_s)
        task.cancel()
        await asyncio.wait({task}, timeout=0.5)
    elif not task.cancelled() and task.exception() is not None:
        log.warning("%s failed: %s", what, task.exception())


class StudioController(QObject):
    """See module docstring. Create it on the GUI thread with the qasync loop running."""

    sig_units_found = Signal(list)  # list[FoundUnit]
    sig_state_changed = Signal(str)  # state text for the status bar and panels
    sig_message = Signal(str, str)  # (level "info" | "error", text)
    sig_unit_status = Signal(object)  # protocol Status, after every status read
    sig_writeback_done = Signal(object)  # WriteBackReport
    sig_writeback_unresolved = Signal(object)  # Status | None, after a reconnect
    sig_calibration_reset = Signal()  # samples and fits forgotten (views clear)
    sig_site_changed = Signal(object)  # ExpectedField | None

    def __init__(self, options: GuiOptions, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.options = options
        self.scenario: str | None = options.link_spec().scenario
        self.link: Link | None = None
        self._link_spec: LinkSpec | None = None
        self._link_stack: contextlib.AsyncExitStack | None = None
        self._link_lock = asyncio.Lock()
        self.session: StreamSession | None = None
        self.units: list[FoundUnit] = []
        self.unit_status: Status | None = None
        #: the calibration stored on the unit (read after connect and after a write-back);
        #: used for the interference inspection until the live fit is accepted
        self.unit_calibration: Calibration | None = None
        self.site: tuple[float, float] | None = None
        self.expected: ExpectedField | None = None
        self.calibrator = LiveCalibrator(saturation_ut=MAG_SATURATION_UT)
        self.feed = RawFeed()
        self.interference: InterferenceReport | None = None
        #: every flagged segment of the session (the QA report's history), fed by each
        #: rolling inspection; starts over when another unit is connected
        self.interference_log = InterferenceLog()
        #: the latest accepted fit, kept after the calibrator starts over (the QA report's)
        self.session_calibration: SessionCalibration | None = None
        self.last_writeback: WriteBackReport | None = None
        #: the report whose write-back the link cut short (offered again after a reconnect)
        self.interrupted_writeback: QualityReport | None = None
        self._offered_writeback = False
        #: the operations running now (a count each: concurrent commands never clear each other)
        self.busy_ops = BusyTracker()
        self._interference_task: asyncio.Future[InterferenceReport] | None = None
        self._interference_due_s = 0.0
        self._feed_due_s = 0.0  # monotonic time of the next pump that feeds the calibrator
        self._status_task: asyncio.Task[None] | None = None
        #: how long each periodic status read took (s), for the soak's figures
        self.status_read_s: collections.deque[float] = collections.deque(maxlen=3600)
        self._tasks: set[asyncio.Task[Any]] = set()
        self._closed = False
        self._loop_time = asyncio.get_running_loop().time
        #: a recording played through the views instead of the live stream (None: live)
        self.replay_source: ReplaySource | None = None
        #: the studio's own calibrator while a batch's unit is in focus (None: none in focus)
        self._own_calibrator: LiveCalibrator | None = None
        #: the guided accelerometer and gyroscope calibration (fed in `pump()` once started)
        self.imu = ImuCalibration(self._imu_context, self)
        self.connect_inertial_client(write_inertial_calibration)
        self.imu.sig_message.connect(self.sig_message)
        site = options.site()
        if site is not None:
            self.set_site(site)

    # ------------------------------------------------------------------ helpers

    @property
    def link_description(self) -> str:
        spec = self._link_spec or self.options.link_spec(self.scenario)
        return spec.description

    @property
    def connected(self) -> bool:
        return self.session is not None and self.session.state in (
            SessionState.CONNECTED,
            SessionState.STREAMING,
            SessionState.RECONNECTING,
        )

    @property
    def streaming(self) -> bool:
        return self.session is not None and self.session.state is SessionState.STREAMING

    @property
    def busy(self) -> Busy:
        """The most important operation running (Busy.NONE when idle)."""
        return self.busy_ops.current

    def loop_time(self) -> float:
        """The loop's clock (what the session stamps arrivals with), also between runs."""
        return self._loop_time()

    async def stop_reconnecting(self) -> None:
        if self.session is not None:
            await self.session.stop_reconnecting()
            self._error("reconnecting stopped: connect again from the Unit panel")
        self.sig_state_changed.emit(self.state_text())

    def state_text(self) -> str:
        if self.busy is not Busy.NONE:
            return self.busy.value
        if self.session is None:
            return "link open, not connected" if self.link else "no link"
        return self.session.state.value

    def _busy_enter(self, op: Busy) -> None:
        self.busy_ops.enter(op)
        self.sig_state_changed.emit(self.state_text())

    def _busy_leave(self, op: Busy) -> None:
        """`op` finished; the label shows whatever else still runs."""
        self.busy_ops.leave(op)
        self.sig_state_changed.emit(self.state_text())

    def spawn(self, coro: Coroutine[Any, Any, Any], what: str) -> asyncio.Task[Any]:
        """Run a command on the loop; failures become an error message, never an exception."""
        task = asyncio.get_running_loop().create_task(self._guard(coro, what))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def _guard(self, coro: Coroutine[Any, Any, Any], what: str) -> Any:
        try:
            return await coro
        except asyncio.CancelledError:
            raise
        except _LINK_ERRORS as exc:
            self._error(f"{what} failed: {exc or type(exc).__name__}{self._advice(exc)}")
        except Exception as exc:  # a bug: keep the studio alive, say so, log the trace
            log.exception("%s failed", what)
            self._error(f"{what} failed unexpectedly: {type(exc).__name__}: {exc}")
        return None

    def _advice(self, exc: BaseException) -> str:
        spec = self._link_spec or self.options.link_spec(self.scenario)
        if not spec.sim and not spec.hci:
            return (
                " (is a Bluetooth adapter present and powered? Without one, start the studio "
                "with --sim to use the emulated unit)"
            )
        return ""

    def _error(self, text: str) -> None:
        log.warning("%s", text)
        self.sig_message.emit("error", text)

    def _info(self, text: str) -> None:
        log.info("%s", text)
        self.sig_message.emit("info", text)

    # ------------------------------------------------------------------ link

    async def ensure_link(self) -> Link:
        # One link at a time: opening waits for a close in progress (an emulator process
        # still shutting down) and never overwrites a link it did not close.
        async with self._link_lock:
            spec = self.options.link_spec(self.scenario)
            if self.link is not None and spec == self._link_spec:
                return self.link
            await self._close_link_unlocked()
            stack = contextlib.AsyncExitStack()
            try:
                link = await stack.enter_async_context(open_link(spec))
            except BaseException:
                await stack.aclose()
                raise
            self._link_stack, self.link, self._link_spec = stack, link, spec
        self._info(f"link open: {spec.description}")
        self.sig_state_changed.emit(self.state_text())
        return link

    async def _relink(self, link: Link) -> Link:
        """The session's reconnect asks for a usable link: if the emulator process behind it
        died, say so and start a new one (the session then finds the unit on it)."""
        if link is not self.link:
            return self.link or link
        status = link.transport_exit_status
        if status is None:
            return link
        self._error(
            f"the emulated unit's process stopped (exit status {status}): starting a new one"
        )
        async with self._link_lock:
            stack, self._link_stack, self.link = self._link_stack, None, None
            if stack is not None:
                with contextlib.suppress(Exception):
                    await stack.aclose()
            spec = self.options.link_spec(self.scenario)
            new_stack = contextlib.AsyncExitStack()
            try:
                new_link = await new_stack.enter_async_context(open_link(spec))
            except BaseException:
                await new_stack.aclose()
                raise
            self._link_stack, self.link, self._link_spec = new_stack, new_link, spec
        self._info("a new emulated unit process is running: reconnecting")
        return new_link

    def _check_transport(self) -> None:
        """A dead emulator process sends no disconnect event: tell the session."""
        link, session = self.link, self.session
        if link is None or session is None:
            return
        status = link.transport_exit_status
        if status is not None:
            session.declare_link_lost(f"the emulated unit's process exited with status {status}")

    async def _close_link(self) -> None:
        async with self._link_lock:
            await self._close_link_unlocked()

    async def _close_link_unlocked(self) -> None:
        await self.disconnect_unit()
        stack, self._link_stack = self._link_stack, None
        self.link = None
        if stack is not None:
            with contextlib.suppress(Exception):
                await stack.aclose()

    async def set_scenario(self, scenario: str) -> None:
        """Emulated unit only: change its motion (reopens the link; disconnects)."""
        if scenario == self.scenario:
            return
        self.scenario = scenario
        await self._close_link()
        self.reset_calibration()
        self.units = []
        self.sig_units_found.emit([])
        self._info(f"emulated unit motion: {scenario}; scan again to connect")

    # ------------------------------------------------------------------ commands

    async def scan(self, timeout_s: float = SCAN_TIMEOUT_S) -> list[FoundUnit]:
        self._busy_enter(Busy.SCANNING)
        try:
            link = await self.ensure_link()
            units = await link.scan(timeout_s=timeout_s)
        finally:
            self._busy_leave(Busy.SCANNING)
        self.units = units
        self.sig_units_found.emit(units)
        if units:
            self._info(f"found {len(units)} unit(s) advertising the compass service")
        else:
            self._error(
                f"no unit advertising the compass service within {timeout_s:g} s on the "
                f"{link.spec.description}: is the unit on and in range?"
            )
        return units

    async def connect_unit(self, address: str | None = None) -> None:
        self._busy_enter(Busy.CONNECTING)
        try:
            link = await self.ensure_link()
            await self.disconnect_unit()
            session = StreamSession(link, capacity_s=SESSION_CAPACITY_S, relink=self._relink)
            try:
                unit = await session.connect(address, timeout_s=CONNECT_TIMEOUT_S)
            except BaseException:
                await session.close()
                raise
            self.session = session
            self.feed.restart(session)
            self.reset_calibration()
            self.imu.stop()  # its samples were of the unit before
            await self.read_status()
            await self.read_unit_calibration()
            self._forget_session_of_other_unit()
        finally:
            self._busy_leave(Busy.CONNECTING)
        self._info(f"connected to {unit.name} ({unit.address})")
        self._status_task = asyncio.get_running_loop().create_task(self._poll_status())

    async def disconnect_unit(self) -> None:
        if self._status_task is not None:
            self._status_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._status_task
            self._status_task = None
        session, self.session = self.session, None
        if session is not None:
            self._busy_enter(Busy.DISCONNECTING)
            try:
                async with asyncio.timeout(DISCONNECT_TIMEOUT_S):
                    await session.close()
            except TimeoutError:
                log.warning(
                    "the unit did not answer the disconnect within %g s", DISCONNECT_TIMEOUT_S
                )
            finally:
                self._busy_leave(Busy.DISCONNECTING)
            self._info("disconnected")
        self.unit_status = None
        self.unit_calibration = None
        self.sig_state_changed.emit(self.state_text())

    async def read_status(self) -> Status | None:
        if self.session is None or not self.connected:
            return None
        status = await self.session.read_status()
        self.unit_status = status
        self.sig_unit_status.emit(status)
        return status

    async def read_unit_calibration(self) -> Calibration | None:
        """Read compass_calibration; None (and logged) when the unit has none or it is invalid."""
        if self.session is None or not self.connected:
            return None
        try:
            cal = await self.session.compass.read_calibration()
        except ProtocolError as exc:
            self._error(f"the unit's stored calibration is invalid: {exc}")
            self.unit_calibration = None
            return None
        self.unit_calibration = cal if cal.model != 0 else None
        return self.unit_calibration

    async def _poll_status(self) -> None:
        while True:
            await asyncio.sleep(STATUS_PERIOD_S)
            self._check_transport()
            if self.busy_ops.is_running(Busy.WRITING) or self.session is None:
                continue
            if self.session.state not in (SessionState.CONNECTED, SessionState.STREAMING):
                self.sig_state_changed.emit(self.state_text())
                continue
            start_s = time.perf_counter()
            try:
                await asyncio.wait_for(self.read_status(), STATUS_READ_TIMEOUT_S)
            except _LINK_ERRORS as exc:
                log.debug("status read failed: %s", exc)
            else:
                self.status_read_s.append(time.perf_counter() - start_s)
                if self.interrupted_writeback is not None:
                    await self._offer_interrupted_writeback()
            self.sig_state_changed.emit(self.state_text())

    async def start(self, config: StreamConfig) -> None:
        """Start streaming with `config` (restarts the stream if it is running)."""
        session = self.session
        if session is None or not self.connected:
            raise SessionError("connect to a unit first")
        self._busy_enter(Busy.STARTING)
        try:
            if session.state is SessionState.STREAMING:
                await session.stop()
                await session.unsubscribe()  # some bleak backends refuse a second subscribe
            await session.start(config)
        finally:
            self._busy_leave(Busy.STARTING)
        mode = "heading + raw" if config.raw else "heading only"
        self._info(
            f"streaming at {config.rate_hz} Hz, filter {'on' if config.filter_on else 'off'}, "
            f"accel {config.accel.name.lower()}, {mode}"
        )

    async def stop(self) -> None:
        if self.session is None:
            return
        await self.session.stop()
        await self.session.unsubscribe()
        self.sig_state_changed.emit(self.state_text())
        self._info("stream stopped")

    async def write_calibration(self) -> WriteBackReport | None:
        """Write the accepted calibration: write -> read back -> compare -> commit -> status."""
        report = self.calibrator.accepted
        if report is None or report.fit is None:
            self._error(
                "nothing to write: no good or acceptable calibration yet (see the reasons and "
                "hints in the calibration panel)"
            )
            return None
        problem = self._replay_unit_mismatch()
        if problem:
            self._error(problem)
            return None
        return await self._write_back(report)

    def _replay_unit_mismatch(self) -> str:
        """While a replay is shown its fit is of the recorded unit: never write it to another."""
        source, status = self.replay_source, self.unit_status
        if source is None or status is None:
            return ""
        recorded = source.recording.metadata.get("serial", "").strip()
        try:
            serial = int(recorded, 16) if recorded.lower().startswith("0x") else int(recorded)
        except ValueError:
            return (
                "this fit comes from a replayed recording that names no unit serial: "
                "not written (close the replay to write a live fit)"
            )
        if serial != status.serial:
            return (
                f"this fit comes from a recording of unit 0x{serial:08X}; the connected unit "
                f"is 0x{status.serial:08X}: not written"
            )
        return ""

    async def _write_back(self, report: QualityReport) -> WriteBackReport | None:
        if self.session is None or not self.connected or report.fit is None:
            self._error("connect to a unit first: the calibration is written over BLE")
            return None
        self.interrupted_writeback = None
        written = self._session_calibration_of(report)  # refits go on while writing
        self._busy_enter(Busy.WRITING)
        try:
            wb = await write_calibration(self.session.compass, report.fit.to_protocol)
        finally:
            self._busy_leave(Busy.WRITING)
        self.last_writeback = wb
        self.session_calibration = written.with_writeback(wb)
        self.sig_writeback_done.emit(wb)
        if wb.ok:
            self._info("calibration written, read back, confirmed and committed")
            # samples measured under the old calibration must not feed the next fit
            self.reset_calibration()
        else:
            failed = wb.failed_step
            self._error(
                f"write-back failed at step {failed.name if failed else '?'}: "
                f"{failed.message if failed else wb.summary()}"
                + (
                    "; the unit drops an uncommitted calibration when the link drops: "
                    "on reconnect you can write it again or discard it"
                    if wb.link_lost
                    else ""
                )
            )
            if wb.link_lost:
                self.interrupted_writeback = report
        with contextlib.suppress(*_LINK_ERRORS):
            await self.read_status()
            await self.read_unit_calibration()
        await self._store_record(report, written=wb.ok)
        return wb

    async def write_stored_calibration(
        self, calibration: Calibration, what: str
    ) -> WriteBackReport | None:
        """Write a stored calibration (a record, a file) to the unit: write, read back,
        compare, commit. A link lost on the way leaves nothing behind: the unit drops an
        uncommitted calibration when its central disconnects."""
        if self.session is None or not self.connected:
            self._error("connect to a unit first: the calibration is written over BLE")
            return None
        self._busy_enter(Busy.WRITING)
        try:
            wb = await write_calibration(self.session.client, calibration)
        finally:
            self._busy_leave(Busy.WRITING)
        self.last_writeback = wb
        self.sig_writeback_done.emit(wb)
        if wb.ok:
            self._info(f"{what} written, read back, confirmed and committed")
            self.reset_calibration()
        else:
            failed = wb.failed_step
            self._error(
                f"writing {what} failed at step {failed.name if failed else '?'}: "
                f"{failed.message if failed else wb.summary()}"
            )
        with contextlib.suppress(*_LINK_ERRORS):
            await self.read_status()
            await self.read_unit_calibration()
        return wb

    async def _offer_interrupted_writeback(self) -> None:
        """After a reconnect: read what the unit runs now and offer Commit or Discard."""
        if self.interrupted_writeback is None or self._offered_writeback:
            return
        self._offered_writeback = True
        status = await self.read_status()
        await self.read_unit_calibration()
        self.sig_writeback_unresolved.emit(status)

    async def resolve_interrupted_writeback(self, *, commit: bool) -> None:
        """Commit: write the interrupted calibration again (write, read back, compare,
        commit). Discard: tell the unit to drop anything uncommitted and forget it."""
        report, self.interrupted_writeback = self.interrupted_writeback, None
        self._offered_writeback = False
        if report is None or self.session is None or not self.connected:
            return
        if commit:
            await self._write_back(report)
            return
        step = await discard_calibration(self.session.compass)
        await self.read_status()
        await self.read_unit_calibration()
        if step.ok:
            self._info("interrupted write-back discarded: the unit runs its stored calibration")
        else:
            self._error(f"discard failed: {step.message}")

    async def _store_record(self, report: QualityReport, *, written: bool) -> None:
        status = self.unit_status
        serial = status.serial if status else None
        firmware = status.firmware_text if status else None
        location = (self.site[0], self.site[1], 0.1) if self.site else None
        source = f"the studio's live calibration, {self._unit_words()}"

        def store() -> int:
            with records.RecordStore(None) as store_:
                return store_.add(
                    records.record_from_report(
                        report,
                        serial=serial,
                        firmware=firmware,
                        written=written,
                        location=location,
                        source=source,
                    )
                )

        try:
            record_id = await asyncio.get_running_loop().run_in_executor(None, store)
        except Exception as exc:  # noqa: BLE001 - SQLite, a server or the disk: a message
            self._error(f"could not store the calibration record: {exc}")
            return
        self._info(f"calibration record #{record_id} stored")

    def export_calibration(self, path: Path) -> Path:
        """Save the accepted calibration (else the latest fit) as JSON; ValueError if none."""
        snap = self.calibrator.snapshot
        report = self.calibrator.accepted or (snap.report if snap else None)
        if report is None or report.fit is None:
            raise ValueError("no calibration to export yet: keep turning the unit")
        status = self.unit_status
        location = (
            {"lat_deg": self.site[0], "lon_deg": self.site[1], "alt_km": 0.1, "year": 2026.95}
            if self.site
            else None
        )
        cal = calfile.CalibrationFile.from_report(
            report,
            serial=status.serial if status else None,
            firmware=status.firmware_text if status else None,
            location=location,
        )
        calfile.save(cal, path)
        self._info(f"calibration exported to {path} ({report.verdict.value})")
        return path

    def reset_calibration(self) -> None:
        self.calibrator.reset()
        self.interference = None
        self.sig_calibration_reset.emit()

    def set_site(self, site: tuple[float, float] | None) -> ExpectedField | None:
        """Compare the field with the World Magnetic Model at `site` (lat, lon deg) or not."""
        self.site = site
        self.expected = site_field(*site) if site is not None else None
        self.calibrator.expected = self.expected
        self.sig_site_changed.emit(self.expected)
        return self.expected

    # ------------------------------------------------------------------ IMU calibration

    def _imu_context(self) -> tuple[str, int | None, str | None, tuple[float, float] | None]:
        """Where the IMU procedure's samples come from: (source, serial, firmware, site)."""
        what = "the studio's six-position procedure"
        replay = self.replay_source
        if replay is not None:
            meta = replay.recording.metadata
            return (
                f"{what}, replaying {replay.recording.path}",
                _serial_of(meta.get("serial", "")),
                meta.get("firmware") or None,
                self.site,
            )
        st = self.unit_status
        return (
            f"{what}, {self._unit_words()}",
            st.serial if st else None,
            st.firmware_text if st else None,
            self.site,
        )

    def _unit_words(self) -> str:
        """The connected unit and its link in words (a record's source)."""
        unit = self.session.unit if self.session is not None else None
        name = f"{unit.name} ({unit.address}) on the " if unit is not None else ""
        return f"{name}{self.link_description}"

    def set_inertial_writer(self, writer: InertialWriter | None) -> None:
        """Connect (or drop) what writes an IMU result to the unit; the panel follows."""
        self.imu.set_writer(writer)

    def connect_inertial_client(self, write_one: SensorWriteFn) -> None:
        """Write IMU results with a one-sensor client function `write_one(client, cal)` on the
        connected unit's compass client (accelerometer, then gyroscope)."""

        def client() -> Any:
            if self.session is None:
                raise SessionError("connect to a unit first")
            return self.session.compass

        self.set_inertial_writer(per_sensor_writer(write_one, client))

    async def write_inertial_calibration(self) -> bool:
        """Write the IMU result to the connected unit through the injected writer; refused
        (a message) without one, without a unit, or for a result of another unit."""
        result, status = self.imu.result, self.unit_status
        if self.imu.writer is None or result is None or not self.connected:
            return await self.imu.write(self.connected)  # says why not
        if status is None or result.serial != status.serial:
            recorded = "no unit" if result.serial is None else f"unit 0x{result.serial:08X}"
            connected = f"0x{status.serial:08X}" if status else "unknown (no status read)"
            self._error(
                f"the IMU calibration is of {recorded}; the connected unit is {connected}: "
                "not written"
            )
            return False
        self._busy_enter(Busy.WRITING)
        try:
            return await self.imu.write(self.connected)
        finally:
            self._busy_leave(Busy.WRITING)

    # ------------------------------------------------------------------ display-timer work

    @property
    def view_source(self) -> StreamSession | None:
        """What the views and the calibrator read: the replay while one plays, else the live
        session (a `ReplaySource` offers the rings and fields of a session that they read)."""
        if self.replay_source is not None:
            return cast(StreamSession, self.replay_source)
        return self.session

    def start_replay(self, source: ReplaySource) -> None:
        """Show `source` in every view instead of the live stream; the fit starts over."""
        self.replay_source = source
        self.restart_feed()

    def stop_replay(self) -> None:
        """Back to the live stream (the fit starts over on it)."""
        if self.replay_source is None:
            return
        self.replay_source = None
        self.reset_calibration()
        self.imu.stop()
        self.feed.restart(self.session)

    def restart_feed(self) -> None:
        """Before a seek in the replay: the fit starts over with what is pushed next (the IMU
        procedure stops: its holds would join across the jump)."""
        self.reset_calibration()
        self.imu.stop()
        self.feed.restart(self.view_source)

    def focus_batch_unit(
        self,
        session: StreamSession | None,
        calibrator: LiveCalibrator | None,
        status: Status | None,
    ) -> None:
        """Show a batch's unit in the full views: its session, calibrator and status (the
        batch feeds and closes them; `pump()` leaves them alone). None, None: the studio's
        own calibrator again, no session."""
        if calibrator is not None and self._own_calibrator is None:
            self._own_calibrator = self.calibrator
        if calibrator is None and self._own_calibrator is not None:
            calibrator, self._own_calibrator = self._own_calibrator, None
        self.session = session
        self.calibrator = calibrator or self.calibrator
        self.unit_status = status
        self.sig_calibration_reset.emit()  # views clear, then draw the unit in focus
        if status is not None:
            self.sig_unit_status.emit(status)
        self.sig_state_changed.emit(self.state_text())

    def pump(self) -> None:
        """Move new raw samples into the calibrator and start an interference pass, when due."""
        source = self.view_source
        now_s = time.monotonic()
        # a batch feeds its own calibrators
        if source is None or self._own_calibrator is not None or now_s < self._feed_due_s:
            return
        self._feed_due_s = now_s + FEED_PERIOD_S
        self.feed.keep_recent(int(INTERFERENCE_WINDOW_S * 200))
        fed = self.feed.drain(source, self.calibrator)
        self.imu.feed_from(self.feed, fed)
        self._keep_accepted()
        self._maybe_inspect()

    def _keep_accepted(self) -> None:
        """Keep a newly accepted fit and the samples behind it for the QA report."""
        accepted = self.calibrator.accepted
        if accepted is not None and accepted.fit is not None:
            self.session_calibration = self._session_calibration_of(accepted)

    def _session_calibration_of(self, report: QualityReport) -> SessionCalibration:
        """The kept copy of `report` (made now, with the calibrator's kept samples, when it
        is not the one kept; no samples when the calibrator has started over since)."""
        kept = self.session_calibration
        if kept is not None and kept.report is report:
            return kept
        samples = self.calibrator.kept_samples().mag_ut
        if report is not self.calibrator.accepted:
            samples = samples[:0]
        return SessionCalibration(
            report=report,
            raw_ut=np.array(samples, dtype=np.float64).reshape(-1, 3),
            unit=self.unit_identity(),
            location=self.site,
        )

    def unit_identity(self) -> UnitIdentity:
        """The connected unit's name, serial, firmware and address (what is known)."""
        status = self.session.unit if self.session is not None else None
        st = self.unit_status
        return UnitIdentity(
            name=getattr(status, "name", None),
            serial=st.serial if st else None,
            firmware=st.firmware_text if st else None,
            address=getattr(status, "address", None),
        )

    def _forget_session_of_other_unit(self) -> None:
        kept, st = self.session_calibration, self.unit_status
        if kept is not None and st is not None and kept.unit.serial != st.serial:
            self.session_calibration = None
            self.interference_log = InterferenceLog()

    async def export_qa_report(self, path: Path, note: str = "") -> Path | None:
        """Write the session's QA report (PDF, and the CSV beside it) on an executor."""
        kept = self.session_calibration
        unit = kept.unit if kept is not None else self.unit_identity()
        try:
            report = studio_qa_report(
                unit=unit,
                site=self.site,
                calibration=kept,
                interference=self.interference_log,
                interference_source=(
                    f"the studio's live inspection ({self.link_description}); t_s on the first "
                    "stream's clock, a stream started later laid after it"
                ),
                note=note,
            )
        except ValueError as exc:
            self._error(f"QA report not written: {exc}")
            return None
        try:  # plots and PDF take a second or two: off the GUI thread
            pdf, csv = await asyncio.get_running_loop().run_in_executor(
                None, write_qa_report, report, path
            )
        except OSError as exc:
            self._error(f"QA report not written: {path}: {exc.strerror or exc}")
            return None
        verdict = report.calibration.verdict if report.calibration else "-"
        self._info(f"QA report written: {pdf} and {csv.name} (calibration {verdict})")
        return pdf

    def _maybe_inspect(self) -> None:
        now = time.monotonic()
        if now < self._interference_due_s:
            return
        if self._interference_task is not None and not self._interference_task.done():
            return
        accepted = self.calibrator.accepted
        calibration: Any = accepted.fit if accepted is not None else None
        if calibration is None:
            calibration = self.unit_calibration
        if calibration is None:
            return
        t, mag, acc, gyro = self.feed.recent()
        if t.size < 32:
            return
        source = self.view_source
        rate = source.config.rate_hz if source and source.config else 50
        keep = t >= t[-1] - INTERFERENCE_WINDOW_S
        exp = self.expected
        job = functools.partial(
            inspect_interference,
            t[keep],
            mag[keep],
            acc[keep],
            gyro_radps=gyro[keep] if np.isfinite(gyro[keep]).any() else None,
            calibration=calibration,
            expected_field_ut=exp.intensity_ut if exp else None,
            expected_inclination_deg=exp.inclination_deg if exp else None,
        )
        self._interference_due_s = now + max(INTERFERENCE_PERIOD_S, 32.0 / rate)
        fut = asyncio.get_running_loop().run_in_executor(None, job)
        self._interference_task = fut
        fut.add_done_callback(self._on_interference_done)

    def _on_interference_done(self, fut: asyncio.Future[InterferenceReport]) -> None:
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None:
            log.warning("interference inspection failed: %s", exc)
            return
        self.interference = fut.result()
        self.interference_log.add(self.interference)

    # ------------------------------------------------------------------ shutdown

    async def close(self) -> None:
        """Stop everything within CLOSE_TIMEOUT_S, whatever state the link is in."""
        if self._closed:
            return
        self._closed = True
        await _bounded(self._close_all(), CLOSE_TIMEOUT_S, "closing")
        self.calibrator.close_soon()

    async def _close_all(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        with contextlib.suppress(Exception):
            await self._close_link()
        if self._interference_task is not None:
            with contextlib.suppress(Exception):
                await self._interference_task
