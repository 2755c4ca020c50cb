"""The studio's main window: panels on the left, live plots in the middle, coverage and
calibration on the right, status bar below; one display timer drives every view.

Owns `MainWindow`. GUI thread (the qasync loop's thread). The window wires panel signals to
`StudioController` commands (run as tasks on the loop) and controller signals back to the
panels. Every `1 / DISPLAY_FPS` s the timer calls `controller.pump()` (raw samples into the
calibrator) and asks the visible views to pull their data (`refresh`); no view is ever drawn
from a BLE callback.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import functools
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QAction, QCloseEvent, QKeySequence
from PySide6.QtWidgets import (
    QFileDialog,
    QGroupBox,
    QInputDialog,
    QMainWindow,
    QMenu,
    QMessageBox,
    QScrollArea,
    QSplitter,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from compass_studio.device.link import FoundUnit
from compass_studio.device.link_health import LinkCondition, link_health
from compass_studio.device.session import StreamConfig
from compass_studio.device.writeback import WriteBackReport
from compass_studio.files import calfile
from compass_studio.files.calfile import CalibrationFile
from compass_studio.files.records import CalibrationRecord, RecordStore, RecordStoreError
from compass_studio.gui import theme
from compass_studio.gui.batch_tiles import install_batch
from compass_studio.gui.calibration_panel import CalibrationPanel
from compass_studio.gui.controller import Busy, StudioController
from compass_studio.gui.coverage_map import CoverageMap
from compass_studio.gui.device_panel import DevicePanel
from compass_studio.gui.display_clock import DisplayClock
from compass_studio.gui.ellipsoid_view import EllipsoidView
from compass_studio.gui.gl_support import gl_unavailable_reason
from compass_studio.gui.heading_plot import HeadingPlot
from compass_studio.gui.imu_panel import ImuPanel
from compass_studio.gui.interference_panel import InterferencePanel
from compass_studio.gui.link_banner import LinkBanner
from compass_studio.gui.live_recorder import LiveRecorder, RecorderError, recording_metadata
from compass_studio.gui.menus import install_menus
from compass_studio.gui.message_bar import MessageBar
from compass_studio.gui.north import north_reference
from compass_studio.gui.north_control import NorthControl
from compass_studio.gui.options import GuiOptions, gui_sim_scenarios
from compass_studio.gui.plot_controls import PlotToolbar
from compass_studio.gui.plot_export import ExportError, enable_mouse, export_view
from compass_studio.gui.raw_plot import RawAxesPlot
from compass_studio.gui.record_panel import RecordPanel
from compass_studio.gui.records_browser import RecordsBrowser
from compass_studio.gui.replay_bar import ReplayBar
from compass_studio.gui.replay_source import ReplaySource, ReplaySourceError, open_replay
from compass_studio.gui.site_panel import SitePanel
from compass_studio.gui.status_bar import StudioStatusBar
from compass_studio.gui.stream_controls import StreamControls
from compass_studio.jobs.replay_engine import CalibrationChoice, StoredCalibration
from protocol import Status, StatusFlags

if TYPE_CHECKING:
    from compass_studio.gui.ellipsoid3d_view import Ellipsoid3DView

log = logging.getLogger(__name__)

#: minimum widths of the side columns: with the centre they fit a 1366 px wide laptop screen
LEFT_COLUMN_PX = 310
RIGHT_COLUMN_PX = 430
TAB_RAW, TAB_ELLIPSOID, TAB_INTERFERENCE, TAB_3D = 0, 1, 2, 3


def _scroll(widget: QWidget, width: int) -> QScrollArea:
    area = QScrollArea()
    area.setWidget(widget)
    area.setWidgetResizable(True)
    area.setMinimumWidth(width)
    area.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
    return area


class MainWindow(QMainWindow):
    sig_closed = Signal()

    def __init__(self, options: GuiOptions, *, allow_gl: bool = True) -> None:
        super().__init__()
        theme.apply()
        self.options = options
        self.controller = StudioController(options, self)
        self.setWindowTitle("Compass Studio")
        c = self.controller

        self.device_panel = DevicePanel(
            c.link_description, gui_sim_scenarios() if options.sim else (), c.scenario
        )
        self.stream_controls = StreamControls()
        self.site_panel = SitePanel(c.site)
        self.site_panel.show_expected(c.expected)
        left = QWidget()
        left_layout = QVBoxLayout(left)
        left_layout.addWidget(self.device_panel)
        left_layout.addWidget(self.stream_controls)
        left_layout.addWidget(self.site_panel)
        self.north_control = NorthControl()
        left_layout.addWidget(self.north_control)
        self.record_panel = RecordPanel()
        left_layout.addWidget(self.record_panel)
        left_layout.addStretch(1)

        self.heading_plot = HeadingPlot()
        self.raw_plot = RawAxesPlot()
        self.ellipsoid_view = EllipsoidView()
        self.interference_panel = InterferencePanel()
        self.tabs = QTabWidget()
        self.tabs.addTab(self.raw_plot, "Raw axes")
        self.tabs.addTab(self.ellipsoid_view, "Ellipsoid fit (2D)")
        self.tabs.addTab(self.interference_panel, "Interference (QA)")
        self.gl_reason = gl_unavailable_reason() if allow_gl else "3D view not requested"
        self.ellipsoid_3d: Ellipsoid3DView | None = None
        if self.gl_reason is None:
            try:
                from compass_studio.gui.ellipsoid3d_view import Ellipsoid3DView as View3D

                self.ellipsoid_3d = View3D()
                self.tabs.addTab(self.ellipsoid_3d, "Ellipsoid 3D")
                self.ellipsoid_view.set_gl_note("A 3D view is in the 'Ellipsoid 3D' tab.")
            except Exception as exc:  # noqa: BLE001 - the optional 3D view never breaks the studio
                log.warning("3D view disabled: %s", exc)
                self.gl_reason = f"3D view failed to start: {exc}"
                self.ellipsoid_3d = None
        if self.gl_reason is not None:
            log.info("3D ellipsoid view off: %s", self.gl_reason)
            self.ellipsoid_view.set_gl_note(f"(3D view off: {self.gl_reason}.)")
        self.imu_panel = ImuPanel()
        self.tabs.addTab(self.imu_panel, "IMU calibration")
        self.tabs.setCurrentIndex(TAB_ELLIPSOID)
        centre_split = QSplitter(Qt.Orientation.Vertical)
        centre_split.addWidget(self.heading_plot)
        centre_split.addWidget(self.tabs)
        centre_split.setStretchFactor(0, 2)
        centre_split.setStretchFactor(1, 5)
        self.heading_plot.setMinimumHeight(300)  # the readout over the compass rose
        centre = QWidget()
        centre_layout = QVBoxLayout(centre)
        centre_layout.setContentsMargins(0, 0, 0, 0)
        self.status_bar = StudioStatusBar()
        self.message = MessageBar(self.status_bar)
        self.link_banner = LinkBanner()
        centre_layout.addWidget(self.link_banner)
        centre_layout.addWidget(self.message)
        self.replay_bar = ReplayBar()
        centre_layout.addWidget(self.replay_bar)
        self.plot_toolbar = PlotToolbar()
        centre_layout.addWidget(self.plot_toolbar)
        centre_layout.addWidget(centre_split, 1)

        self.coverage_map = CoverageMap()
        self.calibration_panel = CalibrationPanel()
        coverage_box = QGroupBox("Coverage")
        QVBoxLayout(coverage_box).addWidget(self.coverage_map)
        calibration_box = QGroupBox("Calibration")
        QVBoxLayout(calibration_box).addWidget(self.calibration_panel)
        right = QWidget()
        right_layout = QVBoxLayout(right)
        right_layout.addWidget(coverage_box)
        right_layout.addWidget(calibration_box, 1)

        split = QSplitter(Qt.Orientation.Horizontal)
        split.addWidget(_scroll(left, LEFT_COLUMN_PX))
        split.addWidget(centre)
        split.addWidget(_scroll(right, RIGHT_COLUMN_PX))
        split.setStretchFactor(0, 0)
        split.setStretchFactor(1, 1)
        split.setStretchFactor(2, 0)
        # side columns at their minimum, the live views take the rest
        split.setSizes([LEFT_COLUMN_PX, 10 * (LEFT_COLUMN_PX + RIGHT_COLUMN_PX), RIGHT_COLUMN_PX])
        self.setCentralWidget(split)
        self.setStatusBar(self.status_bar)

        self._wire()
        self._wire_plot_tools()
        self._wire_record_replay()
        self._wire_imu()
        self.menu_actions = install_menus(self)
        self.batch_panel = install_batch(self)  # the Batch tab, Unit > Run batch
        self._add_record_replay_menu()
        self.timer = DisplayClock(theme.DISPLAY_FPS, self._on_tick, self)
        self.timer.start()
        self.ticks = 0
        self.disconnect_question: QMessageBox | None = None
        self._shown_condition: LinkCondition | None = None

    # ------------------------------------------------------------------ wiring

    def _wire(self) -> None:
        c = self.controller
        d = self.device_panel
        d.sig_scan_requested.connect(lambda: c.spawn(c.scan(), "scan"))
        d.sig_connect_requested.connect(lambda a: c.spawn(c.connect_unit(a), "connect"))
        d.sig_disconnect_requested.connect(self._on_disconnect_requested)
        d.sig_scenario_changed.connect(lambda s: c.spawn(c.set_scenario(s), "change motion"))
        s = self.stream_controls
        s.sig_start_requested.connect(self._on_start_requested)
        s.sig_stop_requested.connect(lambda: c.spawn(c.stop(), "stop stream"))
        self.site_panel.sig_site_changed.connect(c.set_site)
        p = self.calibration_panel
        p.sig_write_requested.connect(self._on_write_requested)
        p.sig_export_requested.connect(self._on_export_requested)
        p.sig_reset_requested.connect(c.reset_calibration)
        self.link_banner.sig_stop_trying.connect(
            lambda: c.spawn(c.stop_reconnecting(), "stop reconnecting")
        )
        c.sig_units_found.connect(d.show_units)
        c.sig_state_changed.connect(self._on_state_changed)
        c.sig_message.connect(self._on_message)
        c.sig_unit_status.connect(self._on_unit_status)
        c.sig_writeback_done.connect(self._on_writeback_done)
        c.sig_writeback_unresolved.connect(self._on_writeback_unresolved)
        p.sig_resolve_requested.connect(self._on_resolve_requested)
        c.sig_calibration_reset.connect(self._on_calibration_reset)
        c.sig_site_changed.connect(self.site_panel.show_expected)

    def _wire_plot_tools(self) -> None:
        self.north_date: dt.date | None = (
            None  # None: today; a replayed recording's date while replaying
        )
        self.north_control.sig_north_changed.connect(lambda _n: self.apply_north())
        self.controller.sig_site_changed.connect(lambda _e: self.apply_north())
        self.apply_north()
        bar = self.plot_toolbar
        bar.sig_window_changed.connect(self.set_window_s)
        bar.sig_reset_requested.connect(self.reset_views)
        bar.sig_export_requested.connect(self._on_plot_export_requested)
        bar.sig_pause_changed.connect(lambda _p: self._on_state_changed(""))
        for view in (self.heading_plot, self.raw_plot, self.ellipsoid_view):
            enable_mouse(view)
        self.set_window_s(bar.window_s())

    def _wire_imu(self) -> None:
        c, panel = self.controller, self.imu_panel
        imu = c.imu
        panel.sig_start_requested.connect(imu.start)
        panel.sig_compute_requested.connect(imu.compute)
        panel.sig_save_requested.connect(self._on_imu_save_requested)
        panel.sig_write_requested.connect(
            lambda: c.spawn(c.write_inertial_calibration(), "write the IMU calibration")
        )
        imu.sig_result.connect(panel.show_result)
        imu.sig_changed.connect(self._on_imu_changed)
        imu.sig_written.connect(panel.show_written)
        imu.sig_writer_changed.connect(panel.set_writer_connected)
        panel.set_writer_connected(imu.writer is not None)

    def _on_imu_changed(self) -> None:
        """Started, started over or stopped: the panel shows it now, not at the next tick."""
        self.imu_panel.show_result(None)
        self.imu_panel.refresh(self.controller.imu.procedure.view())

    def _on_imu_save_requested(self) -> None:
        result = self.controller.imu.result
        if result is None:
            return
        name = f"imu-{result.serial:08X}.json" if result.serial is not None else "imu.json"
        path = self._ask_path(
            "Save the IMU calibration (NAME-accel.json and NAME-gyro.json)",
            name,
            "Calibration JSON (*.json)",
            save=True,
        )
        if path is not None:
            self.save_imu_calibration(path)

    def save_imu_calibration(self, path: Path) -> asyncio.Task[object]:
        """The IMU result's files beside `path` and its records (on an executor)."""
        return self.controller.spawn(self.controller.imu.save(path), "save the IMU calibration")

    def apply_north(self) -> None:
        """Headings against the chosen north, with the declination at the site and date."""
        ref = north_reference(self.north_control.choice(), self.controller.site, self.north_date)
        self.heading_plot.set_north(ref)
        self.north_control.show_reference(ref)

    def set_window_s(self, window_s: float) -> None:
        self.heading_plot.set_window_s(window_s)
        self.raw_plot.set_window_s(window_s)

    def reset_views(self) -> None:
        self.heading_plot.reset_view()
        self.raw_plot.reset_view()
        self.ellipsoid_view.reset_view()
        for plot in (
            self.interference_panel.field_plot,
            self.interference_panel.dip_plot,
            self.interference_panel.spectrum_plot,
        ):
            plot.autoRange()

    def export_plot(self, target: str, path: Path) -> Path | None:
        """The heading plot (`target` "heading") or the current tab's plots as PNG/SVG/CSV."""
        view = self.heading_plot if target == "heading" else self.tabs.currentWidget()
        try:
            export_view(view, path)
        except (ExportError, OSError) as exc:
            self._on_message("error", f"plot export failed: {exc}")
            return None
        self.status_bar.showMessage(f"plot exported to {path}", 5000)
        return path

    def _on_plot_export_requested(self, target: str, fmt: str) -> None:
        name = "heading" if target == "heading" else "plot"
        filters = {"png": "PNG image (*.png)", "svg": "SVG drawing (*.svg)", "csv": "CSV (*.csv)"}
        path, _ = QFileDialog.getSaveFileName(self, "Export plot", f"{name}.{fmt}", filters[fmt])
        if path:
            self.export_plot(target, Path(path))

    # ------------------------------------------------------------------ record and replay

    def _wire_record_replay(self) -> None:
        #: the folder file dialogs open in (the last one used)
        self.last_directory = Path.home()
        #: the unit connected last time (settings): preselected after a scan
        self.last_unit_address: str | None = None
        self.controller.sig_units_found.connect(self._select_last_unit)
        self.records_browser: RecordsBrowser | None = None
        panel = self.record_panel
        panel.sig_record_clicked.connect(self._on_record_clicked)
        panel.sig_open_clicked.connect(self._on_open_recording_clicked)
        panel.sig_failed.connect(lambda text: self._on_message("error", text))
        panel.sig_indicator.connect(self.plot_toolbar.recording_label.setText)
        panel.sig_finished.connect(
            lambda p: self._on_message("info", f"recording saved: {p.path} ({p.rows} rows)")
        )
        self.replay_bar.sig_seek.connect(self.seek_replay)
        self.replay_bar.sig_close_requested.connect(self.close_replay)
        self.replay_bar.sig_calibration_requested.connect(self._on_replay_calibration)

    def _select_last_unit(self, units: list[FoundUnit]) -> None:
        """Preselect the unit used last time (settings), when it is among those found."""
        for row, unit in enumerate(units):
            if unit.address == self.last_unit_address:
                self.device_panel.table.selectRow(row)

    def _add_record_replay_menu(self) -> None:
        file_menu = self.menuBar().actions()[0].menu()
        assert isinstance(file_menu, QMenu)
        first = file_menu.actions()[0] if file_menu.actions() else None
        for key, text, shortcut, slot in (
            ("open_recording", "&Open recording…", "Ctrl+O", self._on_open_recording_clicked),
            ("record", "&Record stream…", "Ctrl+R", self._on_record_clicked),
            ("records", "Calibration re&cords…", "Ctrl+Shift+R", self.open_records_browser),
        ):
            action = QAction(text, self)
            action.setShortcut(QKeySequence(shortcut))
            action.triggered.connect(slot)
            if first is None:
                file_menu.addAction(action)
            else:
                file_menu.insertAction(first, action)
            self.menu_actions[key] = action
        if first is not None:
            file_menu.insertSeparator(first)

    def open_records_browser(self) -> RecordsBrowser:
        """The records browser (one per window), shown and loaded."""
        if self.records_browser is None:
            browser = RecordsBrowser(self.controller.spawn, self)
            browser.last_directory = self.last_directory
            browser.sig_write_requested.connect(
                lambda record, cal: self.controller.spawn(
                    self.write_record(record, cal), "write a stored calibration"
                )
            )
            self.records_browser = browser
        status = self.controller.unit_status
        if status is not None and not self.records_browser.serial_edit.text():
            self.records_browser.serial_edit.setText(f"0x{status.serial:08X}")
        self.records_browser.show()
        self.records_browser.raise_()
        self.records_browser.reload()
        return self.records_browser

    async def write_record(self, record: CalibrationRecord, cal: CalibrationFile) -> bool:
        """Write a stored record's calibration to the connected unit (the usual write, read
        back, compare, commit); refused for a record of another unit."""
        c, browser = self.controller, self.records_browser
        status = c.unit_status
        problem = ""
        if status is None or not c.connected:
            problem = "connect to a unit first: the calibration is written over BLE"
        elif record.serial is not None and record.serial != status.serial:
            problem = (
                f"record #{record.id} is of unit 0x{record.serial:08X}, the connected unit is "
                f"0x{status.serial:08X}: not written"
            )
        if problem:
            if browser is not None:
                browser.show_write_result(problem, ok=False)
            self._on_message("error", problem)
            return False
        wb = await c.write_stored_calibration(cal.to_protocol(), f"record #{record.id}")
        if wb is None:
            return False
        steps = "; ".join(
            f"{st.name} {'ok' if st.ok else 'FAILED: ' + st.message}" for st in wb.steps
        )
        if wb.ok and record.id is not None:
            record_id = record.id

            def mark() -> None:
                with RecordStore(browser.url() if browser else None) as store:
                    store.mark_written(record_id)

            try:
                await asyncio.get_running_loop().run_in_executor(None, mark)
            except RecordStoreError as exc:
                steps += f"; the record could not be marked written: {exc}"
        if browser is not None:
            browser.show_write_result(
                ("confirmed and committed: " if wb.ok else "not written: ") + steps, ok=wb.ok
            )
        return wb.ok

    def _ask_path(self, title: str, name: str, filters: str, *, save: bool) -> Path | None:
        start = str(self.last_directory / name)
        dialog = QFileDialog.getSaveFileName if save else QFileDialog.getOpenFileName
        path, _ = dialog(self, title, start, filters)
        if not path:
            return None
        self.last_directory = Path(path).parent
        return Path(path)

    def _on_record_clicked(self) -> None:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = self._ask_path(
            "Record the stream", f"recording-{stamp}.csv", "Recording CSV (*.csv)", save=True
        )
        if path is not None:
            self.start_recording(path)

    def start_recording(self, path: Path) -> LiveRecorder | None:
        """Record the live stream into `path` from now until Stop (or the stream ends)."""
        c = self.controller
        session = c.session
        try:
            if self.record_panel.recording:
                raise RecorderError("a recording is running already: stop it first")
            if session is None or not c.streaming:
                raise RecorderError("start a stream first: there is nothing to record")
            metadata = recording_metadata(
                session, c.unit_status, c.site, dt.datetime.now(dt.UTC).astimezone()
            )
            recorder = LiveRecorder(session, path, metadata)
        except RecorderError as exc:
            self._on_message("error", f"cannot record: {exc}")
            return None
        self.record_panel.start(recorder)
        return recorder

    def _on_open_recording_clicked(self) -> None:
        path = self._ask_path(
            "Open a raw recording", "", "Recording CSV (*.csv);;All files (*)", save=False
        )
        if path is not None:
            self.controller.spawn(self.open_recording(path), "open recording")

    def _on_replay_calibration(self, key: str) -> None:
        source = self.controller.replay_source
        if source is None:
            return
        choice: CalibrationChoice
        if key == "file":
            cal_path = self._ask_path(
                "Replay with a calibration file", "", "Calibration JSON (*.json)", save=False
            )
            if cal_path is None:
                self.replay_bar.show_source(source)  # the choice shown goes back
                return
            try:
                cal = calfile.load(cal_path)
            except (ValueError, OSError) as exc:
                self._on_message("error", f"cannot use {cal_path}: {exc}")
                self.replay_bar.show_source(source)
                return
            choice = StoredCalibration.from_arrays(cal.offset_ut, cal.soft_iron_inverse)
        else:
            choice = "none" if key == "none" else "auto"
        self.controller.spawn(
            self.open_recording(source.recording.path, calibration=choice), "replay again"
        )

    async def open_recording(
        self, path: Path, *, calibration: CalibrationChoice = "auto"
    ) -> ReplaySource | None:
        """Run `path` through the firmware (on a worker thread) and play it in the views;
        `calibration` as `replay --calibration` (auto, none, or a stored calibration)."""
        self.status_bar.showMessage(f"replaying {path.name} through the firmware…", 5000)
        loop = asyncio.get_running_loop()
        job = functools.partial(open_replay, path, calibration=calibration)
        try:
            recording = await loop.run_in_executor(None, job)
        except ReplaySourceError as exc:
            self._on_message("error", f"cannot replay: {exc}")
            return None
        self.close_replay()
        source = ReplaySource(recording)
        self.controller.start_replay(source)
        self.north_date = recording.date()
        site = recording.site()
        if site is not None:
            self.site_panel.edit.setText(f"{site[0]:.4f}, {site[1]:.4f}")
            self.controller.set_site(site)
        self.apply_north()
        source.playing = True
        self.replay_bar.show_source(source)
        self._on_message(
            "info",
            f"replaying {path.name}: {recording.duration_s:.1f} s at {recording.rate_hz} Hz "
            "through the firmware (calibration views included)",
        )
        return source

    def seek_replay(self, t_s: float) -> None:
        source = self.controller.replay_source
        if source is None:
            return
        self.controller.restart_feed()
        source.seek(t_s)

    def close_replay(self) -> None:
        if self.controller.replay_source is None:
            return
        self.controller.stop_replay()
        self.replay_bar.show_source(None)
        self.north_date = None
        self.apply_north()

    # ------------------------------------------------------------------ slots

    def _on_state_changed(self, _text: str) -> None:
        c = self.controller
        busy = c.busy is not Busy.NONE
        self.device_panel.set_busy(busy)
        name = c.session.unit.name if c.session and c.session.unit else ""
        self.device_panel.set_connected(c.connected, name)
        if c.busy is Busy.BATCH:  # the batch owns every unit's connection: Stop ends it
            self.device_panel.disconnect_button.setEnabled(False)
        if not busy:
            self.device_panel.connect_button.setEnabled(
                bool(self.device_panel.units) and not c.connected
            )
        self.device_panel.set_link_description(c.link_description)
        self.stream_controls.set_state(connected=c.connected and not busy, streaming=c.streaming)
        self.status_bar.refresh(c)
        recorder = self.record_panel.recorder
        if recorder is not None and (recorder.session is not c.session or not c.connected):
            self.record_panel.stop(reason="the unit was disconnected")
        self.record_panel.set_can_record(c.streaming)

    def _on_message(self, level: str, text: str) -> None:
        self.message.show_message(level, text)

    def _on_unit_status(self, status: Status) -> None:
        c = self.controller
        name = c.session.unit.name if c.session and c.session.unit else ""
        self.device_panel.show_status(name, status)

    def _on_start_requested(self, config: StreamConfig) -> None:
        # the Start button is disabled while the unit is configured: keep the focus off the
        # edit fields Qt would otherwise move it to
        self.tabs.setFocus()
        # No redraws while the unit is configured (stop, rate, start: a few write round trips),
        # so the restart is quick; every stream of the new run starts at counter 0 (session).
        self.timer.stop()
        task = self.controller.spawn(self.controller.start(config), "start stream")
        task.add_done_callback(lambda _task: self.timer.start())

    def _on_write_requested(self) -> None:
        self.calibration_panel.show_writeback(None, running=True)
        self.controller.spawn(self.controller.write_calibration(), "write calibration")

    def _on_writeback_done(self, report: WriteBackReport) -> None:
        self.calibration_panel.show_writeback(report)
        self.calibration_panel.show_unresolved("")

    def _on_writeback_unresolved(self, status: Status | None) -> None:
        running = "unknown (the status read failed)"
        if status is not None:
            pending = bool(status.flags & StatusFlags.CALIBRATION_UNCOMMITTED)
            running = f"{status.calibration_state.name.lower().replace('_', ' ')}" + (
                ", with an uncommitted calibration" if pending else ", nothing uncommitted"
            )
        self.calibration_panel.show_unresolved(
            "The last write-back was cut short by the link. The unit now runs: "
            f"{running}. Write the calibration again and commit it, or discard it?"
        )

    def _on_resolve_requested(self, commit: bool) -> None:
        self.calibration_panel.show_unresolved("")
        c = self.controller
        if commit:
            self.calibration_panel.show_writeback(None, running=True)
        c.spawn(c.resolve_interrupted_writeback(commit=commit), "resolve the write-back")

    def _on_disconnect_answered(self, result: int) -> None:
        if result == QMessageBox.StandardButton.Yes:
            self.controller.spawn(self.controller.disconnect_unit(), "disconnect")

    def _on_disconnect_requested(self) -> None:
        c = self.controller
        if not c.busy_ops.is_running(Busy.WRITING):
            c.spawn(c.disconnect_unit(), "disconnect")
            return
        box = QMessageBox(
            QMessageBox.Icon.Warning,
            "Write-back in progress",
            "A calibration is being written to the unit. Disconnecting now leaves the write "
            "unfinished (the unit then drops the uncommitted calibration). Disconnect anyway?",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
            self,
        )
        box.setDefaultButton(QMessageBox.StandardButton.No)
        box.finished.connect(
            lambda result: (
                result == QMessageBox.StandardButton.Yes
                and c.spawn(c.disconnect_unit(), "disconnect")
            )
        )
        self.disconnect_question = box
        box.open()  # not exec(): the loop (BLE, the write itself) keeps running

    def _on_export_requested(self) -> None:
        path, _ = QFileDialog.getSaveFileName(
            self, "Export calibration", "calibration.json", "Calibration JSON (*.json)"
        )
        if path:
            self.export_to(Path(path))

    def ask_qa_report(self) -> None:
        """File, Export QA report: where to, and a note; written on an executor."""
        c = self.controller
        if c.session_calibration is None:
            self._on_message(
                "error",
                "QA report: nothing calibrated yet: stream, turn the unit until a fit is "
                "accepted, then export",
            )
            return
        serial = c.session_calibration.unit.serial
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        name = f"qa-report-{serial:08X}-{stamp}.pdf" if serial is not None else f"qa-{stamp}.pdf"
        path = self._ask_path("Export QA report", name, "QA report PDF (*.pdf)", save=True)
        if path is None:
            return
        if path.suffix.lower() != ".pdf":
            path = path.with_name(path.name + ".pdf")
        note, ok = QInputDialog.getMultiLineText(
            self, "QA report note", "A note for the report (may be empty):", ""
        )
        c.spawn(c.export_qa_report(path, note if ok else ""), "export the QA report")

    def export_to(self, path: Path) -> Path | None:
        try:
            return self.controller.export_calibration(path)
        except (ValueError, OSError) as exc:
            self._on_message("error", f"export failed: {exc}")
            return None

    def _on_calibration_reset(self) -> None:
        self.heading_plot.clear()
        self.ellipsoid_view.clear()
        if self.ellipsoid_3d is not None:
            self.ellipsoid_3d.clear()
        self.coverage_map.clear()
        self.calibration_panel.clear()
        self.interference_panel.clear()

    def _on_tick(self) -> None:
        c = self.controller
        self.ticks += 1
        try:
            c.pump()
            health = link_health(c.session, c.loop_time())
            if health.condition is not self._shown_condition:  # e.g. streaming -> reconnecting
                self._shown_condition = health.condition
                self._on_state_changed("")
            self.link_banner.show_health(health)
            session = c.view_source  # the replay while one plays
            if session is not c.session:
                health = link_health(session, c.loop_time())
            self.heading_plot.show_health(health)
            snapshot = c.calibrator.snapshot
            tab = self.tabs.currentIndex()
            if self.plot_toolbar.paused:  # frozen plots; the rings and the calibrator go on
                tab = -1
            else:
                self.heading_plot.refresh(session, health.data_age_s)
            if tab == TAB_RAW:
                self.raw_plot.refresh(session)
            elif tab == TAB_ELLIPSOID:
                self.ellipsoid_view.refresh(session, snapshot)
            elif tab == TAB_INTERFERENCE:
                self.interference_panel.refresh(c.interference)
            elif tab == TAB_3D and self.ellipsoid_3d is not None:
                self.ellipsoid_3d.refresh(session, snapshot)
            if self.tabs.currentWidget() is self.imu_panel:
                self.imu_panel.refresh(c.imu.procedure.view())
                self.imu_panel.set_can_write(c.connected and c.busy is Busy.NONE)
            self.coverage_map.refresh(snapshot)
            self.calibration_panel.refresh(snapshot, c.connected and c.busy is Busy.NONE)
            if self.ticks % 10 == 0:
                self.status_bar.refresh(c)
        except Exception:  # a view bug must not stop the timer or the studio
            log.exception("display update failed")

    # ------------------------------------------------------------------ lifecycle

    async def start_up(self) -> None:
        """What happens right after the window shows: scan on the emulated link, and with
        auto_connect connect to the first unit and start the stream as the controls say."""
        c = self.controller
        self._on_state_changed("")
        self._prepare_tabs()
        if not (self.options.sim or self.options.auto_connect):
            return
        units = await c._guard(c.scan(), "scan")
        if not units or not self.options.auto_connect:
            return
        preferred = [u for u in units if u.address == self.last_unit_address]
        await c._guard(c.connect_unit((preferred or units)[0].address), "connect")
        if c.connected:
            self.timer.stop()
            try:
                await c._guard(c.start(self.stream_controls.config()), "start stream")
            finally:
                self.timer.start()

    def _prepare_tabs(self) -> None:
        """Lay out and paint every hidden tab page once, before data flows: a page's first
        show costs tens of milliseconds of polish and layout, which would otherwise land in one
        display frame when the technician first switches to it. The OpenGL page is left out
        (grabbing it hidden would create its context off screen)."""
        for index in range(self.tabs.count()):
            page = self.tabs.widget(index)
            hidden = index != self.tabs.currentIndex()
            if page is not None and hidden and page is not self.ellipsoid_3d:
                page.grab()

    def closeEvent(self, event: QCloseEvent) -> None:
        self.timer.stop()
        self.record_panel.stop()  # a recording running is finished and kept
        self.sig_closed.emit()
        event.accept()
