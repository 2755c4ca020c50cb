"""The records browser: the store's calibrations of a unit, two side by side, export, and a
stored calibration written back to the emulated unit (write, read back, compare, commit)."""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

import pytest
from PySide6.QtCore import QItemSelectionModel
from pytestqt.qtbot import QtBot

from compass_studio.files import calfile
from compass_studio.files.records import CalibrationRecord, RecordStore
from compass_studio.gui.main_window import MainWindow
from compass_studio.gui.options import GuiOptions
from compass_studio.gui.records_browser import (
    LIST_COLUMNS,
    comparison_rows,
    parse_serial,
    record_calibration_file,
)
from protocol import CalibrationState

from .conftest import close_window, open_window, wait_until

pytest.importorskip("firmware_sim.device.unit")

SERIAL = 0x0A11


def _record(offset_x: float, *, serial: int = SERIAL, day: int = 1) -> CalibrationRecord:
    return CalibrationRecord(
        serial=serial,
        firmware="1.0.0",
        created=dt.datetime(2026, 12, day, 12, 0, tzinfo=dt.UTC),
        model=10,
        offset_ut=(offset_x, -7.0, 4.0),
        soft_iron_inverse=((1.02, 0.01, 0.0), (0.01, 0.98, 0.0), (0.0, 0.0, 1.0)),
        field_ut=52.7,
        fit_error_pct=0.8,
        rms_residual_ut=0.3,
        gaps_pct=10.0,
        variance_pct=1.0,
        wobble_pct=1.0,
        sample_count=300,
        verdict="good",
        source="test",
    )


def test_parse_serial_and_comparison() -> None:
    assert parse_serial("") is None
    assert parse_serial("2577") == parse_serial("0x0A11") == SERIAL
    for bad in ("abc", "0xZZ", "-1", str(2**32)):
        with pytest.raises(ValueError, match="serial"):
            parse_serial(bad)
    a, b = _record(12.0), _record(13.5)
    rows = {label: (ta, tb, differ) for label, ta, tb, differ in comparison_rows(a, b)}
    assert rows["hard iron V (µT)"][2] and "12.00" in rows["hard iron V (µT)"][0]
    assert not rows["field B"][2]
    assert all(not d for _, _, _, d in comparison_rows(a, None))


def test_an_accelerometer_record_is_labelled_and_refused_in_words() -> None:
    """A record of the IMU tab (or `calibrate --sensor accel`) says its sensor in the list, and
    export and Write refuse it saying what it is (not as a magnetometer record without a fit)."""
    mag = _record(12.0)
    accel = dataclasses.replace(
        mag, id=7, model=7, field_ut=None, sensor="accel", inertial='{"verdict":"good"}'
    )
    sensor_of = dict(LIST_COLUMNS)["sensor"]
    assert (sensor_of(mag), sensor_of(accel)) == ("mag", "accel")
    rows = {label: (ta, tb) for label, ta, tb, _ in comparison_rows(mag, accel)}
    assert rows["accelerometer / gyroscope figures"] == ("—", '{"verdict":"good"}')
    assert record_calibration_file(mag).offset_ut == (12.0, -7.0, 4.0)
    with pytest.raises(calfile.CalFileError, match="#7 is the accelerometer's calibration"):
        record_calibration_file(accel)


async def test_browse_compare_export_and_write_back(qtbot: QtBot, tmp_path: Path) -> None:
    with RecordStore(None) as store:  # the conftest's private store
        ids = [store.add(_record(12.0, day=1)), store.add(_record(13.5, day=2))]
        other = store.add(_record(1.0, serial=0x0B22, day=3))
    window: MainWindow = open_window(GuiOptions(sim=True, auto_connect=True))
    c = window.controller
    try:
        await window.start_up()
        await wait_until(lambda: c.connected and c.unit_status is not None, 20, "connected")
        browser = window.open_records_browser()
        assert browser.serial_edit.text() == "0x00000A11"  # the connected unit's records
        await wait_until(lambda: "calibration(s)" in browser.status.text(), 20, "first load")
        records = await browser.load()
        assert records is not None and [r.id for r in records] == ids[::-1]  # newest first
        assert browser.table.rowCount() == 2 and "2 calibration(s)" in browser.status.text()

        model = browser.table.selectionModel()
        flags = QItemSelectionModel.SelectionFlag.Select | QItemSelectionModel.SelectionFlag.Rows
        model.select(browser.table.model().index(1, 0), flags)  # Ctrl+click the second
        assert [r.id for r in browser.selected()] == ids[::-1]
        header_a = browser.compare.horizontalHeaderItem(0)
        assert header_a is not None and header_a.text() == f"A: #{ids[1]}"
        labels = [
            browser.compare.verticalHeaderItem(i).text() for i in range(browser.compare.rowCount())
        ]  # type: ignore[union-attr]
        v_row = labels.index("hard iron V (µT)")
        cell_a, cell_b = browser.compare.item(v_row, 0), browser.compare.item(v_row, 1)
        assert cell_a is not None and cell_b is not None
        assert "13.50" in cell_a.text() and "12.00" in cell_b.text()

        assert await browser.export_csv(tmp_path / "records.csv") == 2
        assert len((tmp_path / "records.csv").read_text().splitlines()) == 3
        out = browser.export_json(records[0], tmp_path / "cal.json")
        assert out is not None and calfile.load(out).offset_ut[0] == pytest.approx(13.5)

        browser.serial_edit.setText("0x")
        assert await browser.load() is None and "serial" in browser.status.text()

        # write record A back to the unit: confirmed, committed, marked written
        assert await window.write_record(records[0], calfile.load(out))
        assert "confirmed and committed" in browser.write_result.text()
        assert c.unit_status is not None
        assert c.unit_status.calibration_state in (
            CalibrationState.STORED,
            CalibrationState.STORED_AND_RUNTIME,
        )
        assert c.unit_calibration is not None
        assert c.unit_calibration.offset_ut[0] == pytest.approx(13.5, abs=0.01)
        with RecordStore(None) as store:
            written = {r.id: r.written for r in store.list()}
        assert written[ids[1]] and not written[ids[0]]
        # a record of another unit is refused before anything is sent
        with RecordStore(None) as store:
            foreign = next(r for r in store.list() if r.id == other)
        assert not await window.write_record(foreign, calfile.load(out))
        assert "not written" in browser.write_result.text()
    finally:
        await close_window(window)
