"""The device panel: the link in use, scan, the units found (name, address, RSSI), connect and
disconnect, the connected unit's status; for the emulated unit, its motion.

Owns `DevicePanel`. GUI thread. Button presses leave as signals (`sig_scan_requested`,
`sig_connect_requested(address)`, `sig_disconnect_requested`, `sig_scenario_changed(name)`);
results come in through `show_units()`, `show_status()` and `set_connected()`.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from compass_studio.device.link import FoundUnit
from protocol import CalibrationState, Status, StatusFlags

CALIBRATION_STATE_TEXT = {
    CalibrationState.NONE: "not calibrated",
    CalibrationState.RUNTIME: "runtime hard iron only",
    CalibrationState.STORED: "stored calibration",
    CalibrationState.STORED_AND_RUNTIME: "stored + runtime hard iron",
}


#: what the panel says for each status flag (every flag the protocol defines has one)
FLAG_TEXT = {
    StatusFlags.SATURATION: "saturation seen",
    StatusFlags.INTERFERENCE: "interference",
    StatusFlags.BUFFER_FILLING: "buffer filling",
    StatusFlags.CALIBRATION_IN_NVM: "calibration in NVM",
    StatusFlags.CALIBRATION_UNCOMMITTED: "NOT COMMITTED",
    StatusFlags.NVM_ERROR: "NVM UNREADABLE (started uncalibrated)",
}


def status_text(status: Status) -> str:
    flags = [text for flag, text in FLAG_TEXT.items() if status.flags & flag]
    fw = status.firmware_text
    fit = "n/a" if status.fit_error_pct is None else f"{status.fit_error_pct:.2f} %"
    field = "n/a" if status.field_ut is None else f"{status.field_ut:.1f} µT"
    return (
        f"serial {status.serial:#06x}, firmware {fw}, {status.rate_hz} Hz\n"
        f"{CALIBRATION_STATE_TEXT.get(status.calibration_state, '?')}; unit's fit error {fit}, "
        f"field {field}\n"
        f"flags: {', '.join(flags) if flags else 'none'}; buffer {status.buffer_count} samples"
    )


class DevicePanel(QGroupBox):
    sig_scan_requested = Signal()
    sig_connect_requested = Signal(str)
    sig_disconnect_requested = Signal()
    sig_scenario_changed = Signal(str)

    def __init__(
        self,
        link_description: str,
        scenarios: tuple[str, ...] = (),
        scenario: str | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__("Unit", parent)
        self.link_label = QLabel(link_description)
        self.link_label.setWordWrap(True)
        self.scenario_combo = QComboBox()
        self.scenario_combo.addItems(list(scenarios))
        if scenario:
            self.scenario_combo.setCurrentText(scenario)
        self.scenario_combo.setToolTip("How the emulated unit moves")
        self.scenario_combo.currentTextChanged.connect(self.sig_scenario_changed)
        self.scan_button = QPushButton("Scan")
        self.connect_button = QPushButton("Connect")
        self.disconnect_button = QPushButton("Disconnect")
        self.table = QTableWidget(0, 3)
        self.table.setHorizontalHeaderLabels(["name", "address", "RSSI"])
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.setMaximumHeight(92)
        self.info = QLabel("Not connected.")
        self.info.setWordWrap(True)
        self.info.setStyleSheet("color: #24292f;")
        self.units: list[FoundUnit] = []
        self._name = ""
        self._status_text = ""
        self._connected = False
        self.scan_button.clicked.connect(self.sig_scan_requested)
        self.connect_button.clicked.connect(self._on_connect_clicked)
        self.table.cellDoubleClicked.connect(lambda *_: self._on_connect_clicked())
        self.disconnect_button.clicked.connect(self.sig_disconnect_requested)
        form = QFormLayout()
        form.addRow("Link:", self.link_label)
        if scenarios:
            form.addRow("Motion:", self.scenario_combo)
        buttons = QHBoxLayout()
        buttons.addWidget(self.scan_button)
        buttons.addWidget(self.connect_button)
        buttons.addWidget(self.disconnect_button)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addLayout(buttons)
        layout.addWidget(self.table)
        layout.addWidget(self.info)
        self.set_connected(False)

    def selected_address(self) -> str | None:
        rows = self.table.selectionModel().selectedRows()
        if rows:
            return self.units[rows[0].row()].address
        return self.units[0].address if self.units else None

    def _on_connect_clicked(self) -> None:
        address = self.selected_address()
        if address is None:
            self.info.setText("Scan first, then pick a unit to connect to.")
            return
        self.sig_connect_requested.emit(address)

    def show_units(self, units: list[FoundUnit]) -> None:
        self.units = list(units)
        self.table.setRowCount(len(units))
        for r, unit in enumerate(units):
            rssi = "n/a" if unit.rssi is None else f"{unit.rssi} dBm"
            for c, text in enumerate((unit.name, unit.address, rssi)):
                self.table.setItem(r, c, QTableWidgetItem(text))
        if units:
            self.table.selectRow(0)
        self.connect_button.setEnabled(bool(units) and not self._connected)

    def set_connected(self, connected: bool, name: str = "") -> None:
        self._connected = connected
        self.connect_button.setEnabled(bool(self.units) and not connected)
        self.disconnect_button.setEnabled(connected)
        if not connected:
            self._status_text = ""
            self.info.setText("Not connected.")
        else:
            self._name = name or self._name
            self._show_info()

    def _show_info(self) -> None:
        head = f"Connected to {self._name}." if self._name else "Connected."
        self.info.setText(head + ("\n" + self._status_text if self._status_text else ""))

    def set_busy(self, busy: bool) -> None:
        self.scan_button.setEnabled(not busy)
        if busy:
            self.connect_button.setEnabled(False)

    def show_status(self, name: str, status: Status | None) -> None:
        if status is None:
            return
        self._name = name or self._name
        self._status_text = status_text(status)
        self._show_info()

    def set_link_description(self, text: str) -> None:
        self.link_label.setText(text)
