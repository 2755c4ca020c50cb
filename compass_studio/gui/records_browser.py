"""The records browser: every stored calibration (of one unit, or all), two of them side by
side, export (the list as CSV, one record as a calibration JSON file), and writing a stored
calibration back to the connected unit (write, read back, compare, commit: `device.writeback`
through the controller).

Owns `RecordsBrowser` (a non-modal dialog) and the Qt-free helpers `parse_serial`,
`record_calibration_file` and `comparison_rows`. GUI thread; the store (`files.records`: SQLite
by default, PostgreSQL or any SQL server by URL) is read on a worker thread so a slow database
never freezes the window.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import math
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView,
    QDialog,
    QFileDialog,
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from compass_studio.calibration.model import FitModel
from compass_studio.files import calfile
from compass_studio.files.records import (
    CalibrationRecord,
    RecordStore,
    RecordStoreError,
    default_url,
    display_url,
)

#: the background of a compared field whose two values differ
DIFFER_COLOUR = QColor("#fff8c5")
#: the list's columns: (header, text of a record)
LIST_COLUMNS: tuple[tuple[str, Callable[[CalibrationRecord], str]], ...] = (
    ("#", lambda r: str(r.id)),
    ("time (UTC)", lambda r: r.created.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S")),
    ("serial", lambda r: "?" if r.serial is None else f"0x{r.serial:08X}"),
    ("sensor", lambda r: _sensor(r)),
    ("verdict", lambda r: r.verdict),
    ("model", lambda r: f"{r.model}-param" if r.model else "none"),
    ("fit error", lambda r: _num(r.fit_error_pct, "%")),
    ("heading error", lambda r: _num(r.predicted_heading_error_deg, "°")),
    ("written", lambda r: "yes" if r.written else "no"),
)


def _num(value: float | None, unit: str, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.{digits}f}{(' ' if unit and unit not in '%°' else '')}{unit}"


def _vector(v: tuple[float, float, float]) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"


#: what the side-by-side comparison shows: (row label, text of a record)
COMPARISON_ROWS: tuple[tuple[str, Callable[[CalibrationRecord], str]], ...] = (
    *LIST_COLUMNS,
    ("firmware", lambda r: r.firmware or "?"),
    ("source", lambda r: r.source or "?"),
    ("site", lambda r: "?" if r.lat_deg is None else f"{r.lat_deg:.4f}, {r.lon_deg:.4f}"),
    ("hard iron V (µT)", lambda r: _vector(r.offset_ut)),
    ("W⁻¹ row 1", lambda r: _vector(r.soft_iron_inverse[0])),
    ("W⁻¹ row 2", lambda r: _vector(r.soft_iron_inverse[1])),
    ("W⁻¹ row 3", lambda r: _vector(r.soft_iron_inverse[2])),
    ("field B", lambda r: _num(r.field_ut, "µT")),
    ("expected field", lambda r: _num(r.expected_field_ut, "µT")),
    ("RMS residual", lambda r: _num(r.rms_residual_ut, "µT", 3)),
    ("gaps", lambda r: _num(r.gaps_pct, "%")),
    ("variance", lambda r: _num(r.variance_pct, "%")),
    ("wobble", lambda r: _num(r.wobble_pct, "%")),
    ("dip", lambda r: _num(r.dip_deg, "°")),
    ("heading RMS", lambda r: _num(r.predicted_heading_rms_deg, "°")),
    ("samples", lambda r: str(r.sample_count)),
    ("accelerometer / gyroscope figures", lambda r: r.inertial or "—"),
    ("reasons", lambda r: r.reasons or "—"),
)

#: what the sensor names of the records mean, in words
_SENSOR_WORDS = {"mag": "magnetometer", "accel": "accelerometer", "gyro": "gyroscope"}


def _sensor(record: CalibrationRecord) -> str:
    """The record's sensor: mag (also every record from before the sensors), accel or gyro."""
    return record.sensor or "mag"


def parse_serial(text: str) -> int | None:
    """'' -> None (every unit); decimal or 0x.. -> the serial; ValueError with a message."""
    text = text.strip()
    if not text:
        return None
    try:
        serial = int(text, 16) if text.lower().startswith("0x") else int(text)
    except ValueError:
        raise ValueError(f"serial {text!r}: a number, decimal or 0x.. hexadecimal") from None
    if not 0 <= serial < 2**32:
        raise ValueError(f"serial {text!r} is outside 0..0xFFFFFFFF")
    return serial


def comparison_rows(
    a: CalibrationRecord | None, b: CalibrationRecord | None
) -> list[tuple[str, str, str, bool]]:
    """(label, A's text, B's text, differ) for every compared field."""
    rows = []
    for label, text in COMPARISON_ROWS:
        ta = text(a) if a is not None else ""
        tb = text(b) if b is not None else ""
        rows.append((label, ta, tb, a is not None and b is not None and ta != tb))
    return rows


def record_calibration_file(record: CalibrationRecord) -> calfile.CalibrationFile:
    """The record as a calibration file (what `calibrate --out` writes); CalFileError when
    the record holds no fit (a refused calibration) or is an accelerometer's or gyroscope's."""
    sensor = _sensor(record)
    if sensor != "mag":
        raise calfile.CalFileError(
            f"record #{record.id} is the {_SENSOR_WORDS.get(sensor, sensor)}'s calibration: this "
            "browser exports and writes magnetometer calibrations (the IMU calibration tab and "
            f"`compass-studio calibrate --sensor {sensor} --write` write the {sensor}'s)"
        )
    if record.model not in tuple(FitModel) or record.field_ut is None:
        raise calfile.CalFileError(
            f"record #{record.id} holds no calibration to use (verdict {record.verdict})"
        )
    location = (
        None
        if record.lat_deg is None or record.lon_deg is None
        else {"lat_deg": record.lat_deg, "lon_deg": record.lon_deg, "alt_km": record.alt_km or 0.1}
    )
    return calfile.CalibrationFile(
        model=FitModel(record.model),
        offset_ut=record.offset_ut,
        soft_iron_inverse=record.soft_iron_inverse,
        field_ut=record.field_ut,
        fit_error_pct=record.fit_error_pct or 0.0,
        serial=record.serial,
        firmware=record.firmware,
        location=location,
        created=record.created,
    )


def _load(url: str | None, serial: int | None) -> list[CalibrationRecord]:
    with RecordStore(url) as store:
        return store.list(serial=serial)


def _export(url: str | None, serial: int | None, path: Path) -> int:
    with RecordStore(url) as store:
        return store.export_csv(path, serial=serial)


class RecordsBrowser(QDialog):
    """See module docstring. `spawn` runs a coroutine on the loop (the controller's);
    `sig_write_requested(record, CalibrationFile)` asks the window to write it to the unit."""

    sig_write_requested = Signal(object, object)  # CalibrationRecord, CalibrationFile

    def __init__(
        self,
        spawn: Callable[[Coroutine[Any, Any, Any], str], Any],
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("Calibration records")
        self.setModal(False)
        self._spawn = spawn
        self.records: list[CalibrationRecord] = []
        self.last_directory = Path.home()
        self.url_edit = QLineEdit("")
        self.url_edit.setPlaceholderText(f"default: {display_url(default_url())}")
        self.url_edit.setToolTip("sqlite:///FILE or postgresql://user@host/db; empty: default")
        self.serial_edit = QLineEdit("")
        self.serial_edit.setPlaceholderText("all units (or a serial: 2577, 0x0A11)")
        self.load_button = QPushButton("Load")
        self.status = QLabel("")
        self.status.setWordWrap(True)
        self.table = QTableWidget(0, len(LIST_COLUMNS))
        self.table.setHorizontalHeaderLabels([h for h, _ in LIST_COLUMNS])
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.ExtendedSelection)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.verticalHeader().setVisible(False)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.compare = QTableWidget(len(COMPARISON_ROWS), 2)
        self.compare.setHorizontalHeaderLabels(["A", "B"])
        self.compare.setVerticalHeaderLabels([label for label, _ in COMPARISON_ROWS])
        self.compare.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.compare.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.compare.verticalHeader().setDefaultSectionSize(22)
        self.table.verticalHeader().setDefaultSectionSize(22)
        self.export_csv_button = QPushButton("Export list as CSV…")
        self.export_json_button = QPushButton("Export A as calibration JSON…")
        self.write_button = QPushButton("Write A to the unit")
        self.write_button.setToolTip("Write, read back, compare and commit on the connected unit")
        self.write_result = QLabel("")
        self.write_result.setWordWrap(True)
        top = QGridLayout()
        top.addWidget(QLabel("Store:"), 0, 0)
        top.addWidget(self.url_edit, 0, 1)
        top.addWidget(QLabel("Unit:"), 0, 2)
        top.addWidget(self.serial_edit, 0, 3)
        top.addWidget(self.load_button, 0, 4)
        split = QSplitter(Qt.Orientation.Horizontal)
        split.addWidget(self.table)
        split.addWidget(self.compare)
        split.setSizes([560, 520])
        buttons = QHBoxLayout()
        for button in (self.export_csv_button, self.export_json_button, self.write_button):
            buttons.addWidget(button)
        buttons.addStretch(1)
        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addWidget(self.status)
        layout.addWidget(
            QLabel("Select one record (A), or two with Ctrl to compare them side by side.")
        )
        layout.addWidget(split, 1)
        layout.addLayout(buttons)
        layout.addWidget(self.write_result)
        self.resize(1180, 620)
        self.load_button.clicked.connect(self.reload)
        self.serial_edit.returnPressed.connect(self.reload)
        self.url_edit.returnPressed.connect(self.reload)
        self.table.itemSelectionChanged.connect(self._show_comparison)
        self.export_csv_button.clicked.connect(self._on_export_csv)
        self.export_json_button.clicked.connect(self._on_export_json)
        self.write_button.clicked.connect(self._on_write)
        self._show_comparison()

    # ------------------------------------------------------------------ loading

    def url(self) -> str | None:
        return self.url_edit.text().strip() or None

    def reload(self) -> None:
        self._spawn(self.load(), "load the calibration records")

    async def load(self) -> list[CalibrationRecord] | None:
        try:
            serial = parse_serial(self.serial_edit.text())
        except ValueError as exc:
            self._say(str(exc), error=True)
            return None
        self._say("loading…")
        loop = asyncio.get_running_loop()
        try:
            records = await loop.run_in_executor(None, _load, self.url(), serial)
        except RecordStoreError as exc:
            self._say(f"cannot read the records: {exc}", error=True)
            return None
        self.show_records(records)
        who = "every unit" if serial is None else f"unit 0x{serial:08X}"
        self._say(f"{len(records)} calibration(s) of {who}, newest first")
        return records

    def show_records(self, records: list[CalibrationRecord]) -> None:
        self.records = list(records)
        self.table.setRowCount(len(records))
        for row, record in enumerate(records):
            for col, (_, text) in enumerate(LIST_COLUMNS):
                self.table.setItem(row, col, QTableWidgetItem(text(record)))
        if records:
            self.table.selectRow(0)
        self._show_comparison()

    def _say(self, text: str, *, error: bool = False) -> None:
        self.status.setStyleSheet("color: #cf222e; font-weight: 600;" if error else "")
        self.status.setText(text)

    # ------------------------------------------------------------------ selection

    def selected(self) -> list[CalibrationRecord]:
        rows = sorted({index.row() for index in self.table.selectionModel().selectedRows()})
        return [self.records[r] for r in rows if r < len(self.records)]

    def _show_comparison(self) -> None:
        chosen = self.selected()
        a = chosen[0] if chosen else None
        b = chosen[1] if len(chosen) > 1 else None
        self.compare.setHorizontalHeaderLabels(
            [f"A: #{a.id}" if a else "A", f"B: #{b.id}" if b else "B (Ctrl+click a second)"]
        )
        for row, (_, ta, tb, differ) in enumerate(comparison_rows(a, b)):
            for col, text in enumerate((ta, tb)):
                item = QTableWidgetItem(text)
                if differ:
                    item.setBackground(DIFFER_COLOUR)
                item.setToolTip(text)
                self.compare.setItem(row, col, item)
        usable = a is not None and a.model in tuple(FitModel)
        self.export_json_button.setEnabled(usable)
        self.write_button.setEnabled(usable)

    # ------------------------------------------------------------------ actions

    def _ask(self, title: str, name: str, filters: str) -> Path | None:
        path, _ = QFileDialog.getSaveFileName(self, title, str(self.last_directory / name), filters)
        if not path:
            return None
        self.last_directory = Path(path).parent
        return Path(path)

    def _on_export_csv(self) -> None:
        path = self._ask("Export the records", "calibration-records.csv", "CSV (*.csv)")
        if path is not None:
            self._spawn(self.export_csv(path), "export the records")

    async def export_csv(self, path: Path) -> int | None:
        try:
            serial = parse_serial(self.serial_edit.text())
            loop = asyncio.get_running_loop()
            count = await loop.run_in_executor(None, _export, self.url(), serial, path)
        except (ValueError, RecordStoreError, OSError) as exc:
            self._say(f"export failed: {exc}", error=True)
            return None
        self._say(f"{count} record(s) exported to {path}")
        return int(count)

    def _on_export_json(self) -> None:
        chosen = self.selected()
        if chosen:
            path = self._ask(
                "Export the calibration", f"calibration-{chosen[0].id}.json", "JSON (*.json)"
            )
            if path is not None:
                self.export_json(chosen[0], path)

    def export_json(self, record: CalibrationRecord, path: Path) -> Path | None:
        try:
            calfile.save(record_calibration_file(record), path)
        except (ValueError, OSError) as exc:
            self._say(f"export failed: {exc}", error=True)
            return None
        self._say(f"record #{record.id} exported to {path}")
        return path

    def _on_write(self) -> None:
        chosen = self.selected()
        if not chosen:
            return
        try:
            cal = record_calibration_file(chosen[0])
        except ValueError as exc:
            self._say(str(exc), error=True)
            return
        self.write_result.setText(f"writing record #{chosen[0].id} to the unit…")
        self.sig_write_requested.emit(chosen[0], cal)

    def show_write_result(self, text: str, *, ok: bool) -> None:
        self.write_result.setStyleSheet("" if ok else "color: #cf222e; font-weight: 600;")
        self.write_result.setText(text)
