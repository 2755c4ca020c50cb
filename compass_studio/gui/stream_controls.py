"""The stream controls: rate (1-200 Hz, typed), low-pass filter on roll/pitch, accelerometer data
(off, m/s^2, degrees), tilt source (fused by default, gyro-aided, accelerometer), mode (heading
only or heading + raw axes), the unit's buffer refresh while the stream is off
(`compass_refresh`, written at each start as `stream --refresh` does), start/stop.

Owns `StreamControls` and `parse_rate()` (pure). GUI thread. A valid request leaves as
`sig_start_requested(StreamConfig)`; bad input (a rate out of range or not a number) is shown at
once, in words, under the field, and Start refuses it with the same message.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from compass_studio.device.session import StreamConfig
from protocol import RATE_MAX_HZ, RATE_MIN_HZ, REFRESH_DEFAULT_HZ, REFRESH_MAX_HZ, AccelMode
from protocol.control import TiltMode, default_tilt

ACCEL_CHOICES = (
    ("off", AccelMode.OFF),
    ("m/s² per axis", AccelMode.MPS2),
    ("axis angles (°)", AccelMode.DEGREES),
)
MODE_CHOICES = (("heading + raw axes", True), ("heading only", False))
#: The tilt sources, first the default for a unit with a gyroscope (every Oloni unit).
TILT_CHOICES = (
    ("fused (gyro + accel + mag)", TiltMode.FUSED),
    ("gyro-aided", TiltMode.GYRO),
    ("accelerometer (thesis)", TiltMode.ACCEL),
)

#: compass_refresh while the stream is off: the first leaves the unit's own setting (the
#: session writes nothing); 0 saves the unit's power, a faster refresh keeps its buffer
#: ready for the next stream's calibration
REFRESH_CHOICES: tuple[tuple[str, int | None], ...] = (
    ("the unit's setting", None),
    ("off", 0),
    *((f"{hz} Hz" + (" (default)" if hz == REFRESH_DEFAULT_HZ else ""), hz) for hz in (1, 2, 5)),
    (f"{REFRESH_MAX_HZ} Hz", REFRESH_MAX_HZ),
)


def parse_rate(text: str) -> int:
    """A typed rate -> Hz; ValueError whose message says what is wrong and what is allowed."""
    stripped = text.strip().lower().removesuffix("hz").strip()
    if not stripped:
        raise ValueError(f"Enter a sample rate, {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz.")
    try:
        value = float(stripped)
    except ValueError:
        raise ValueError(
            f"'{text.strip()}' is not a rate: enter a whole number of Hz, "
            f"{RATE_MIN_HZ}-{RATE_MAX_HZ}."
        ) from None
    if value != int(value):
        raise ValueError(f"{value:g} Hz: the unit takes whole Hz, {RATE_MIN_HZ}-{RATE_MAX_HZ}.")
    rate = int(value)
    if not RATE_MIN_HZ <= rate <= RATE_MAX_HZ:
        raise ValueError(
            f"{rate} Hz is out of range: the unit samples at {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz."
        )
    return rate


class StreamControls(QGroupBox):
    sig_start_requested = Signal(object)  # StreamConfig
    sig_stop_requested = Signal()

    def __init__(self, rate_hz: int = 50, parent: QWidget | None = None) -> None:
        super().__init__("Stream", parent)
        self.rate_edit = QLineEdit(str(rate_hz))
        self.rate_edit.setToolTip(f"Sample rate, {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz")
        self.rate_error = QLabel("")
        self.rate_error.setWordWrap(True)
        self.rate_error.setStyleSheet("color: #cf222e; font-weight: 600;")
        self.rate_error.setVisible(False)
        self.filter_box = QCheckBox("low-pass roll && pitch")
        self.filter_box.setChecked(True)
        self.tilt_combo = QComboBox()
        for text, _ in TILT_CHOICES:
            self.tilt_combo.addItem(text)
        tilts = [mode for _text, mode in TILT_CHOICES]
        self.tilt_combo.setCurrentIndex(tilts.index(default_tilt(gyro_has_data=True)))
        self.tilt_combo.setToolTip("Where roll, pitch and the heading come from")
        self.accel_combo = QComboBox()
        for text, _ in ACCEL_CHOICES:
            self.accel_combo.addItem(text)
        self.mode_combo = QComboBox()
        for text, _ in MODE_CHOICES:
            self.mode_combo.addItem(text)
        self.mode_combo.setToolTip("Calibration and the raw/ellipsoid views need the raw axes")
        self.refresh_combo = QComboBox()
        for text, _ in REFRESH_CHOICES:
            self.refresh_combo.addItem(text)
        self.refresh_combo.setToolTip(
            "How often the unit refreshes its calibration buffer while the stream is off and it "
            "moves (compass_refresh); written to the unit when the stream starts"
        )
        self.start_button = QPushButton("Start")
        self.stop_button = QPushButton("Stop")
        self.rate_edit.textChanged.connect(self._on_rate_edited)
        self.rate_edit.returnPressed.connect(self._on_start_clicked)
        self.start_button.clicked.connect(self._on_start_clicked)
        self.stop_button.clicked.connect(self.sig_stop_requested)
        form = QFormLayout()
        rate_row = QHBoxLayout()
        rate_row.addWidget(self.rate_edit)
        rate_row.addWidget(QLabel("Hz"))
        form.addRow("Rate:", rate_row)
        form.addRow("", self.rate_error)
        form.addRow("Filter:", self.filter_box)
        form.addRow("Tilt:", self.tilt_combo)
        form.addRow("Accel data:", self.accel_combo)
        form.addRow("Mode:", self.mode_combo)
        form.addRow("Idle refresh:", self.refresh_combo)
        buttons = QHBoxLayout()
        buttons.addWidget(self.start_button)
        buttons.addWidget(self.stop_button)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addLayout(buttons)
        self.set_state(connected=False, streaming=False)

    def _on_rate_edited(self, text: str) -> None:
        try:
            parse_rate(text)
        except ValueError as exc:
            self.show_error(str(exc))
        else:
            self.show_error("")

    def show_error(self, text: str) -> None:
        self.rate_error.setText(text)
        self.rate_error.setVisible(bool(text))
        self.rate_edit.setStyleSheet("border: 2px solid #cf222e;" if text else "")

    def config(self) -> StreamConfig:
        """The configuration asked for; ValueError (message for the technician) if invalid."""
        rate = parse_rate(self.rate_edit.text())
        return StreamConfig(
            rate_hz=rate,
            filter_on=self.filter_box.isChecked(),
            accel=ACCEL_CHOICES[self.accel_combo.currentIndex()][1],
            raw=MODE_CHOICES[self.mode_combo.currentIndex()][1],
            tilt=TILT_CHOICES[self.tilt_combo.currentIndex()][1],
            refresh_hz=REFRESH_CHOICES[self.refresh_combo.currentIndex()][1],
        )

    def set_request(self, rate_hz: int, *, raw: bool) -> None:
        """Preset the rate and the mode (heading only, or heading + raw axes)."""
        self.rate_edit.setText(str(rate_hz))
        modes = [value for _text, value in MODE_CHOICES]
        self.mode_combo.setCurrentIndex(modes.index(raw))

    def _on_start_clicked(self) -> None:
        try:
            config = self.config()
        except ValueError as exc:
            self.show_error(str(exc))
            return
        self.show_error("")
        self.sig_start_requested.emit(config)

    def set_state(self, *, connected: bool, streaming: bool) -> None:
        self.start_button.setEnabled(connected)
        self.start_button.setText("Apply (restart)" if streaming else "Start")
        self.stop_button.setEnabled(connected and streaming)
