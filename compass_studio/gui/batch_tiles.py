"""The batch tab: a tile per unit of the tray (serial, link, rate, coverage, verdict, written),
the batch's settings and its Run / Stop buttons; a click on a tile puts that unit in focus in
the full views (heading, raw, ellipsoid, calibration panel).

Owns `UnitTile`, `BatchPanel` and `install_batch(window)` (the tab, the Unit menu's "Run batch"
action). GUI thread. The tiles never draw per sample: a clock of their own (`TILE_REFRESH_S`)
reads each unit's run while the tab is visible and sets a label only when its text changed. A
grid of 4 columns holds 8 units in two rows inside the tab of a 1366x768 window; more units
scroll.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QAction, QKeySequence, QMouseEvent
from PySide6.QtWidgets import (
    QCheckBox,
    QFrame,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QMenu,
    QPushButton,
    QScrollArea,
    QSpinBox,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from compass_studio.gui import theme
from compass_studio.gui.batch_runner import BatchRunner, BatchSettings, TileState, tile_state
from compass_studio.gui.elided_label import ElidedLabel
from compass_studio.jobs.calibrate_all import CalibrateAllSummary

if TYPE_CHECKING:
    from compass_studio.gui.main_window import MainWindow

#: how often the tiles read the units (s): a few times a second is enough to watch a tray
TILE_REFRESH_S = 0.5
TILE_COLUMNS = 4
TILE_MIN_WIDTH_PX = 128
DEFAULT_DURATION_S = 30
_FOCUS_STYLE = "UnitTile { border: 2px solid #0969da; border-radius: 4px; background: #f0f6ff; }"
_PLAIN_STYLE = "UnitTile { border: 1px solid #d0d7de; border-radius: 4px; background: white; }"
#: the tile's rows: (TileState field, label prefix)
_ROWS = (
    ("link", "link "),
    ("rate", "rate "),
    ("coverage", "coverage "),
    ("verdict", ""),  # the live verdict "so far: good", the final one "good" in bold
    ("written", "written "),
)


def _set_text(label: QLabel, text: str) -> None:
    """Qt relayouts on every setText: set only what changed."""
    if label.text() != text:
        label.setText(text)


class UnitTile(QFrame):
    """One unit's tile; click it to put the unit in focus."""

    sig_clicked = Signal(str)  # the unit's address

    def __init__(self, address: str, name: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.address = address
        self.name = name
        self.setMinimumWidth(TILE_MIN_WIDTH_PX)
        self.setCursor(Qt.CursorShape.PointingHandCursor)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(8, 6, 8, 6)
        layout.setSpacing(1)
        self.serial_label = QLabel(name)
        font = self.serial_label.font()
        font.setBold(True)
        self.serial_label.setFont(font)
        layout.addWidget(self.serial_label)
        self.labels: dict[str, QLabel] = {}
        for key, _prefix in _ROWS:
            label = ElidedLabel("")
            layout.addWidget(label)
            self.labels[key] = label
        self._verdict_style = ("", False)
        self._focused: bool | None = None
        self.set_focused(False)

    def set_focused(self, focused: bool) -> None:
        if focused != self._focused:
            self._focused = focused
            self.setStyleSheet(_FOCUS_STYLE if focused else _PLAIN_STYLE)

    def text(self, key: str) -> str:
        """The text a row shows now (without its prefix); `serial` for the serial."""
        if key == "serial":
            return self.serial_label.text()
        prefix = dict(_ROWS)[key]
        return self.labels[key].text()[len(prefix) :]

    def show_state(self, state: TileState) -> None:
        _set_text(self.serial_label, state.serial)
        for key, prefix in _ROWS:
            _set_text(self.labels[key], prefix + getattr(state, key))
        style = (state.verdict_key, state.final)
        if style != self._verdict_style:
            self._verdict_style = style
            colour = theme.VERDICT_COLOURS.get(state.verdict_key, theme.VERDICT_COLOURS["none"])
            weight = "bold" if state.final else "normal"
            self.labels["verdict"].setStyleSheet(f"color: {colour}; font-weight: {weight};")
        if self.toolTip() != state.error:
            self.setToolTip(state.error)

    def mousePressEvent(self, event: QMouseEvent) -> None:
        if event.button() == Qt.MouseButton.LeftButton:
            self.sig_clicked.emit(self.address)
        super().mousePressEvent(event)


class BatchPanel(QWidget):
    """The batch tab (see module docstring)."""

    def __init__(self, runner: BatchRunner, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.runner = runner
        self.tiles: dict[str, UnitTile] = {}
        layout = QVBoxLayout(self)
        layout.setContentsMargins(6, 6, 6, 6)
        layout.addLayout(self._controls())
        layout.addLayout(self._labels_row())
        self.summary_label = ElidedLabel("No batch yet: Run batch calibrates every unit found.")
        layout.addWidget(self.summary_label)
        grid_host = QWidget()
        self.grid = QGridLayout(grid_host)
        self.grid.setContentsMargins(0, 0, 0, 0)
        self.grid.setSpacing(6)
        self.grid.setAlignment(Qt.AlignmentFlag.AlignTop)
        for column in range(TILE_COLUMNS):  # the tiles share the tab's width
            self.grid.setColumnStretch(column, 1)
        scroll = QScrollArea()
        scroll.setWidget(grid_host)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QFrame.Shape.NoFrame)
        layout.addWidget(scroll, 1)
        runner.sig_units_changed.connect(self._sync_tiles)
        runner.sig_focus_changed.connect(self._show_focus)
        runner.sig_finished.connect(self._on_finished)
        self.clock = QTimer(self)
        self.clock.setInterval(int(TILE_REFRESH_S * 1000))
        self.clock.timeout.connect(self.refresh)

    def _controls(self) -> QHBoxLayout:
        row = QHBoxLayout()
        self.run_button = QPushButton("Run batch")
        self.run_button.setToolTip(
            "Scan, connect every unit, calibrate each live (and write it when accepted)"
        )
        self.run_button.clicked.connect(self.start_batch)
        self.stop_button = QPushButton("Stop")
        self.stop_button.setEnabled(False)
        self.stop_button.clicked.connect(self.runner.stop)
        self.write_box = QCheckBox("write when accepted")
        self.duration = QSpinBox()
        self.duration.setRange(5, 600)
        self.duration.setValue(DEFAULT_DURATION_S)
        self.duration.setSuffix(" s")
        self.duration.setToolTip("how long each unit streams into its calibration")
        for widget in (self.run_button, self.stop_button, self.write_box, self.duration):
            row.addWidget(widget)
        row.addStretch(1)
        return row

    def _labels_row(self) -> QHBoxLayout:
        row = QHBoxLayout()
        self.station_edit = QLineEdit()
        self.operator_edit = QLineEdit()
        self.batch_edit = QLineEdit()
        for edit, hint in (
            (self.station_edit, "station"),
            (self.operator_edit, "operator"),
            (self.batch_edit, "batch (default: its time)"),
        ):
            edit.setPlaceholderText(hint)
            edit.setMinimumWidth(60)
            row.addWidget(edit)
        return row

    def settings(self) -> BatchSettings:
        def label(edit: QLineEdit) -> str | None:
            return edit.text() if edit.text().strip() else None

        return BatchSettings(
            duration_s=float(self.duration.value()),
            write=self.write_box.isChecked(),
            station=label(self.station_edit),
            operator=label(self.operator_edit),
            batch=label(self.batch_edit),
        )

    def show_and_start(self) -> None:
        tabs = self.parentWidget()
        while tabs is not None and not isinstance(tabs, QTabWidget):
            tabs = tabs.parentWidget()
        if tabs is not None:
            tabs.setCurrentWidget(self)
        self.start_batch()

    def start_batch(self) -> None:
        if self.runner.start(self.settings()) is None:
            return
        self._set_running(True)
        _set_text(self.summary_label, "Scanning for units…")
        self.clock.start()

    def _set_running(self, running: bool) -> None:
        self.run_button.setEnabled(not running)
        self.stop_button.setEnabled(running)
        for widget in (
            self.write_box,
            self.duration,
            self.station_edit,
            self.operator_edit,
            self.batch_edit,
        ):
            widget.setEnabled(not running)

    def _sync_tiles(self) -> None:
        """Tiles for the units the runner knows (new batch: the old tiles go)."""
        runs = self.runner.runs
        for address in [a for a in self.tiles if a not in runs]:
            tile = self.tiles.pop(address)
            self.grid.removeWidget(tile)
            tile.deleteLater()
        for address, run in runs.items():
            if address not in self.tiles:
                tile = UnitTile(address, run.found.name)
                tile.sig_clicked.connect(self.runner.focus)
                index = len(self.tiles)
                self.grid.addWidget(tile, index // TILE_COLUMNS, index % TILE_COLUMNS)
                self.tiles[address] = tile
        self.refresh()

    def _show_focus(self, address: str) -> None:
        for tile_address, tile in self.tiles.items():
            tile.set_focused(tile_address == address)

    def refresh(self) -> None:
        """Read every unit once (visible only: a hidden tab costs nothing)."""
        self.runner.poll()
        if not self.isVisible():
            return
        now_s = self.runner.controller.loop_time()
        runner = self.runner
        for address, tile in self.tiles.items():
            run = runner.runs.get(address)
            tile.show_state(tile_state(run, runner.results.get(address), tile.name, now_s))
        if runner.running:
            done = len(runner.results)
            _set_text(
                self.summary_label,
                f"batch {runner.batch}: {len(runner.runs)} units, {done} finished",
            )

    def _on_finished(self, summary: CalibrateAllSummary | None) -> None:
        self.clock.stop()
        self._set_running(False)
        self.refresh()
        if summary is None:
            _set_text(self.summary_label, "Batch stopped or failed (see the message above).")
            return
        good = summary.count("good")
        acceptable = summary.count("acceptable")
        _set_text(
            self.summary_label,
            f"batch {summary.batch}: {len(summary.units)} units, {good} good, "
            f"{acceptable} acceptable, {summary.count('poor')} poor, "
            f"{summary.count('refused')} refused, {summary.written} written, "
            f"{summary.failed} failed",
        )


def install_batch(window: MainWindow) -> BatchPanel:
    """The Batch tab (after the window's tabs), View > Batch, and Unit > Run batch (Ctrl+B)."""
    runner = BatchRunner(window.controller, window)
    panel = BatchPanel(runner)
    index = window.tabs.addTab(panel, "Batch")
    menus = {a.text(): a.menu() for a in window.menuBar().actions()}
    show = QAction("Batch", window)
    show.setShortcut(QKeySequence(f"Ctrl+{index + 1}"))
    show.triggered.connect(lambda: window.tabs.setCurrentWidget(panel))
    run = QAction("Run &batch (every unit)", window)
    run.setShortcut(QKeySequence("Ctrl+B"))
    run.triggered.connect(panel.show_and_start)
    for menu_name, action in (("&View", show), ("&Unit", run)):
        menu = menus.get(menu_name)
        if isinstance(menu, QMenu):
            if menu_name == "&Unit":
                menu.addSeparator()
            menu.addAction(action)
    window.menu_actions["batch"] = run
    return panel
