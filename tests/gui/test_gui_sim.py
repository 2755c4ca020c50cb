"""The studio's main window against the emulated unit (offscreen Qt, qasync loop; the unit runs
in a second process as with `compass-studio --sim`): scan -> connect -> bad rate refused with a
message -> stream a figure-eight -> live fit, coverage, heading, raw and interference views fill
-> export -> write-back confirmed -> restart at 100 Hz (nothing lost) -> stop -> the committed
calibration is still on the unit after switching its motion to magnet-approach.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from PySide6.QtWidgets import QFileDialog
from pytestqt.qtbot import QtBot

from compass_studio.files import calfile
from compass_studio.files.records import RecordStore
from compass_studio.gui.controller import Busy
from compass_studio.gui.main_window import TAB_ELLIPSOID, TAB_INTERFERENCE, TAB_RAW, MainWindow
from compass_studio.gui.options import GuiOptions
from compass_studio.gui.stream_controls import REFRESH_CHOICES
from protocol import StatusFlags

from .conftest import close_window, open_window, wait_until

pytest.importorskip("firmware_sim.device.unit")


def _window(_qtbot: QtBot, options: GuiOptions) -> MainWindow:
    window: MainWindow = open_window(options)
    return window


_close = close_window


async def test_scan_connect_stream_calibrate_write(
    qtbot: QtBot, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    window = _window(qtbot, GuiOptions(sim=True))
    c = window.controller
    try:
        t0 = time.perf_counter()
        await window.start_up()  # --sim: scans at once
        assert window.device_panel.table.rowCount() == 1
        name_item = window.device_panel.table.item(0, 0)
        assert name_item is not None and name_item.text() == "Oloni-0A11"
        assert window.stream_controls.start_button.isEnabled() is False  # not connected yet

        window.device_panel.connect_button.click()
        connect_s = await wait_until(
            lambda: c.connected and c.unit_status is not None, 15, "connect"
        )
        assert "serial 0x0a11" in window.device_panel.info.text()

        # a rate typed out of range: a clear message, and nothing is sent to the unit
        controls = window.stream_controls
        controls.rate_edit.setText("500")
        assert controls.rate_error.isVisibleTo(window)
        assert "500 Hz is out of range" in controls.rate_error.text()
        assert "1-200 Hz" in controls.rate_error.text()
        controls.start_button.click()
        await asyncio.sleep(0.3)
        assert not c.streaming and c.session is not None and c.session.config is None
        controls.rate_edit.setText("abc")
        assert "not a rate" in controls.rate_error.text()

        controls.rate_edit.setText("50")
        assert not controls.rate_error.isVisibleTo(window)
        # the buffer refresh while the stream is off: written to the unit at the start
        refresh_index = [hz for _text, hz in REFRESH_CHOICES].index(2)
        controls.refresh_combo.setCurrentIndex(refresh_index)
        assert controls.config().refresh_hz == 2
        coverage_before = window.coverage_map.counts
        controls.start_button.click()
        t_start = time.perf_counter()
        await wait_until(lambda: c.streaming, 5, "streaming")
        assert controls.start_button.text() == "Apply (restart)"
        assert c.session is not None
        assert (await c.session.compass.read_refresh()).rate_hz == 2

        first_fit_s = await wait_until(lambda: c.calibrator.snapshot is not None, 10, "first fit")
        await wait_until(lambda: window.heading_plot.points_drawn > 50, 10, "headings drawn")
        await wait_until(
            lambda: window.coverage_map.counts != coverage_before, 10, "coverage map change"
        )
        await wait_until(lambda: c.calibrator.accepted is not None, 35, "accepted")
        accepted_s = time.perf_counter() - t_start
        await asyncio.sleep(0.2)  # one more display tick
        snap = c.calibrator.snapshot
        assert snap is not None
        covered = sum(1 for n in window.coverage_map.counts if n)
        verdict = window.calibration_panel.verdict.text()
        stats = c.session.stats() if c.session else None
        print(
            f"\nGUI sim: connect {connect_s:.2f} s, first fit {first_fit_s:.2f} s after start, "
            f"accepted {accepted_s:.1f} s after start; refit #{snap.sequence} "
            f"{snap.report.summary()}; coverage {covered}/100; verdict label '{verdict}'; "
            f"heading points {window.heading_plot.points_drawn}; stats {stats}"
        )
        assert covered >= 30  # accepted on its predicted heading error, before every region fills
        await wait_until(lambda: window.heading_plot.points_drawn > 100, 10, "100 headings")
        assert window.heading_plot.readout.text().endswith(("N", "E", "S", "W"))
        assert window.calibration_panel.table.rowCount() >= 9
        assert "Bc = W⁻¹ (Br − V)" in window.calibration_panel.model.text()
        assert window.calibration_panel.write_button.isEnabled()
        assert window.ellipsoid_view.points_drawn > 100
        assert window.ellipsoid_view.calibrated_drawn > 100
        assert stats is not None and stats.lost == 0 and stats.received > 300
        assert "received" in window.status_bar.counts.text()

        window.tabs.setCurrentIndex(TAB_RAW)
        await wait_until(lambda: window.raw_plot.points_drawn > 100, 2, "raw axes drawn")
        window.tabs.setCurrentIndex(TAB_INTERFERENCE)
        await wait_until(
            lambda: window.interference_panel.report is not None, 5, "interference report"
        )
        summary = window.interference_panel.summary.text()
        assert "expected" in summary and "µT" in summary
        window.tabs.setCurrentIndex(TAB_ELLIPSOID)

        exported = tmp_path / "cal.json"
        monkeypatch.setattr(
            QFileDialog, "getSaveFileName", lambda *a, **k: (str(exported), "Calibration JSON")
        )
        window.calibration_panel.export_button.click()
        assert exported.is_file()
        cal = calfile.load(exported)
        assert int(cal.model) in (4, 7, 10)
        assert 40.0 < cal.field_ut < 65.0

        window.calibration_panel.write_button.click()
        await wait_until(lambda: c.last_writeback is not None, 10, "write-back")
        wb = c.last_writeback
        assert wb is not None
        print("write-back:", wb.summary())
        assert wb.ok, wb.summary()
        steps = window.calibration_panel.steps.text()
        for name in ("write", "read back", "compare", "commit to NVM", "check unit status"):
            assert name in steps
        assert "Written and confirmed" in steps
        status = await c.read_status()
        assert status is not None and status.flags & StatusFlags.CALIBRATION_IN_NVM
        # the studio restarted its own calibration after the write
        snap_after = c.calibrator.snapshot
        assert snap_after is None or snap_after.sequence < snap.sequence

        def records() -> list[object]:
            with RecordStore(None) as store:
                return list(store.list())

        await wait_until(lambda: len(records()) > 0, 5, "calibration record", poll_s=0.2)
        stored = records()
        assert len(stored) == 1 and getattr(stored[0], "written", False)
        # where it came from: the unit and its link, as the IMU tab's records say
        assert getattr(stored[0], "source", "").startswith("the studio's live calibration, ")
        assert "Oloni-0A11" in getattr(stored[0], "source", "")

        # new settings while streaming: the unit restarts at the new rate, accel angles on
        assert c.session is not None
        run_before = c.session.run
        controls.rate_edit.setText("100")
        controls.accel_combo.setCurrentIndex(2)  # axis angles (deg)
        controls.start_button.click()
        await wait_until(lambda: c.session is not None and c.session.run > run_before, 5, "restart")
        assert c.session.config is not None and c.session.config.rate_hz == 100
        window.tabs.setCurrentIndex(TAB_RAW)
        await wait_until(lambda: c.session is not None and c.session.accel.total > 50, 5, "accel")
        await asyncio.sleep(0.3)
        assert window.raw_plot.stream_plot.isVisible()
        assert "angle" in window.raw_plot.stream_plot.titleLabel.text
        restarted = c.session.stats()
        print(f"after restart at 100 Hz: {restarted}")
        # the emulated unit runs in its own process: GUI paints cannot make it drop packets,
        # and a restart starts every stream at counter 0, so nothing is lost
        assert restarted.lost == 0 and restarted.accel_received > 50
        assert restarted.accel_lost == 0 and restarted.raw_lost == 0
        assert abs(restarted.rate_hz - 100) < 20  # the current run's rate, not an average
        assert "(asked 100 Hz)" in window.status_bar.rate.text()
        assert restarted.latency_measurable and restarted.latency_ms_p50 < 1000.0  # not stalled

        window.stream_controls.stop_button.click()
        await wait_until(lambda: not c.streaming, 5, "stream stopped")
        window.device_panel.disconnect_button.click()
        await wait_until(lambda: c.session is None, 5, "disconnected")
        assert window.device_panel.info.text() == "Not connected."
        assert not window.stream_controls.start_button.isEnabled()

        # a new motion is a new emulated unit, but its NVM persists: the calibration committed
        # on the figure-eight is there to judge interference against on magnet-approach
        assert wb.calibration is not None
        window.device_panel.scenario_combo.setCurrentText("magnet-approach")
        await wait_until(
            lambda: c.link is None and not window.device_panel.units, 10, "link closed"
        )
        window.device_panel.scan_button.click()
        await wait_until(
            lambda: window.device_panel.table.rowCount() == 1 and c.busy is Busy.NONE,
            10,
            "rescan",
        )
        window.device_panel.connect_button.click()
        await wait_until(  # connect_unit reads the status, then the calibration
            lambda: c.connected and c.busy is Busy.NONE and c.unit_status is not None,
            15,
            "reconnect",
        )
        assert c.link is not None and c.link.spec.scenario == "magnet-approach"
        assert c.unit_status is not None
        assert c.unit_status.flags & StatusFlags.CALIBRATION_IN_NVM
        assert c.unit_calibration is not None
        assert bytes(c.unit_calibration) == bytes(wb.calibration)
        print(f"whole GUI run {time.perf_counter() - t0:.1f} s")
    finally:
        await _close(window)


async def test_without_bluetooth_the_studio_says_what_to_do(qtbot: QtBot) -> None:
    window = _window(qtbot, GuiOptions())
    try:
        window.device_panel.scan_button.click()
        await wait_until(lambda: window.message.isVisibleTo(window), 10, "error message")
        text = window.message.text()
        print("no-adapter message:", text)
        assert "scan failed" in text and "--sim" in text
        assert window.device_panel.table.rowCount() == 0
        assert window.device_panel.scan_button.isEnabled()
    finally:
        await _close(window)


async def test_changing_the_emulated_motion_reopens_the_link(qtbot: QtBot) -> None:
    window = _window(qtbot, GuiOptions(sim=True))
    c = window.controller
    try:
        await window.start_up()
        assert "figure-eight" in window.device_panel.link_label.text()
        window.device_panel.scenario_combo.setCurrentText("static-flat")
        await wait_until(lambda: c.link is None and not window.device_panel.units, 5, "link closed")
        window.device_panel.scan_button.click()
        await wait_until(lambda: window.device_panel.table.rowCount() == 1, 10, "rescan")
        assert c.link is not None and c.link.spec.scenario == "static-flat"
        assert "static-flat" in window.device_panel.link_label.text()
        # nothing accepted yet: writing is refused in words, not attempted
        assert not window.calibration_panel.write_button.isEnabled()
        assert await c.write_calibration() is None
        assert "nothing to write" in window.message.text()
    finally:
        await _close(window)
