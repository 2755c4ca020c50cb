"""The IMU calibration tab: the guided six-position procedure (the face to put down next as a
picture and a label, the hold's progress, the faces done, live word when the unit moves), then
the accelerometer's and the gyroscope's figures with a verdict each, Save and Write to unit.

Owns `FacePicture` (the unit drawn on a table with the axis that must point up), `ImuPanel`
and the pure helpers `face_label()` and `accel_rows()`/`gyro_rows()`. GUI thread. `refresh(view)`
runs on the display timer while the tab shows and sets a label only when the procedure's view
changed (it changes at most every feed, 10 times a second); presses leave as signals
(`sig_start_requested`, `sig_compute_requested`, `sig_save_requested`, `sig_write_requested`).
"""

from __future__ import annotations

import html
import math

from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QFont, QPainter, QPaintEvent, QPen, QPolygonF
from PySide6.QtWidgets import (
    QFrame,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QScrollArea,
    QSizePolicy,
    QVBoxLayout,
    QWidget,
)

from compass_studio.calibration.inertial import AccelCalibration, GyroCalibration
from compass_studio.gui import theme
from compass_studio.gui.imu_calibration import ImuResult
from compass_studio.gui.imu_procedure import FACE_ORDER, ProcedureView

__all__ = ["FacePicture", "ImuPanel", "accel_rows", "face_label", "gyro_rows"]

NO_WRITER_TIP = "No writer is connected: save the calibration to a file instead."
_OPPOSITE = {"+": "−", "-": "+"}


def face_label(face: str) -> tuple[str, str]:
    """(headline, how to) for a face named by the axis that points up ("+Z" -> "+Z up")."""
    sign, axis = face[0], face[1]
    shown = ("+" if sign == "+" else "−") + axis
    return f"{shown} up", f"lay it on its {_OPPOSITE[sign]}{axis} side, {shown} axis pointing up"


def _num(value: float, fmt: str) -> str:
    return format(value, fmt) if math.isfinite(value) else "–"


def accel_rows(cal: AccelCalibration) -> list[tuple[str, str]]:
    """The accelerometer's figures, units in the names, as (name, value) rows."""
    scale = cal.scale
    return [
        ("bias (m/s²)", "  ".join(_num(v, "+.4f") for v in cal.bias_mps2)),
        ("scale diagonal", "  ".join(_num(scale[i][i], ".5f") for i in range(3))),
        (
            "cross-axis xy xz yz",
            "  ".join(_num(v, "+.5f") for v in (scale[0][1], scale[0][2], scale[1][2])),
        ),
        ("holds' rms of |g| (m/s²)", _num(cal.rms_mps2, ".4f")),
        ("positions seen", f"{cal.positions_seen} of 6 ({' '.join(cal.faces) or 'none'})"),
        ("model", f"{cal.model} parameters, {cal.holds} holds"),
    ]


def gyro_rows(cal: GyroCalibration) -> list[tuple[str, str]]:
    return [
        ("bias (mrad/s)", "  ".join(_num(1e3 * v, "+.3f") for v in cal.bias_radps)),
        ("noise (mrad/s)", "  ".join(_num(1e3 * v, ".3f") for v in cal.noise_radps)),
        ("still (s)", _num(cal.still_s, ".1f")),
    ]


class FacePicture(QWidget):
    """The unit as a box on a table line, the axis that must point up drawn as an arrow."""

    def __init__(self) -> None:
        super().__init__()
        self.face: str | None = None
        self.done = False
        self.setMinimumSize(150, 120)
        self.setSizePolicy(QSizePolicy.Policy.Fixed, QSizePolicy.Policy.Fixed)

    def set_face(self, face: str | None, *, done: bool = False) -> None:
        if (face, done) != (self.face, self.done):
            self.face, self.done = face, done
            self.update()

    def paintEvent(self, event: QPaintEvent) -> None:
        p = QPainter(self)
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        w, h = self.width(), self.height()
        p.setPen(QPen(QColor("#57606a"), 2))
        table_y = h - 14
        p.drawLine(8, table_y, w - 8, table_y)
        box = QRectF(w / 2 - 42, table_y - 34, 84, 34)
        p.setBrush(QColor("#d0d7de"))
        p.drawRoundedRect(box, 5, 5)
        if self.face is None:
            p.drawText(box, Qt.AlignmentFlag.AlignCenter, "all done" if self.done else "–")
            return
        axis = "XYZ".index(self.face[1])
        colour = QColor(theme.AXIS_COLOURS[axis])
        p.setPen(QPen(colour, 4))
        x, top = w / 2, box.top() - 4
        tip = 16.0
        p.drawLine(QPointF(x, top), QPointF(x, tip + 10))
        p.setBrush(colour)
        p.drawPolygon(
            QPolygonF([QPointF(x, tip), QPointF(x - 8, tip + 12), QPointF(x + 8, tip + 12)])
        )
        font = QFont(p.font())
        font.setBold(True)
        font.setPointSizeF(12)
        p.setFont(font)
        sign = "+" if self.face[0] == "+" else "−"
        p.drawText(QRectF(x + 12, tip - 4, 60, 24), Qt.AlignmentFlag.AlignLeft, sign + self.face[1])
        p.setPen(QPen(QColor("#24292f")))
        font.setBold(False)
        font.setPointSizeF(8)
        p.setFont(font)
        under = _OPPOSITE[self.face[0]] + self.face[1]
        p.drawText(box, Qt.AlignmentFlag.AlignCenter, f"{under} side down")


class ImuPanel(QScrollArea):
    """See the module docstring. A scroll area: the figures never widen or heighten the
    window's minimum (it must fit a 1366x768 screen)."""

    sig_start_requested = Signal()
    sig_compute_requested = Signal()
    sig_save_requested = Signal()
    sig_write_requested = Signal()

    def __init__(self) -> None:
        super().__init__()
        self._view: ProcedureView | None = None
        self._can_write = False
        self._has_writer = False
        self.result: ImuResult | None = None

        self.picture = FacePicture()
        self.headline = QLabel("Press Start to begin")
        self.headline.setStyleSheet("font-size: 18pt; font-weight: 700;")
        self.how_to = QLabel(
            "Six faces, each held still for a few seconds; the gyroscope's bias and noise come "
            "from the same holds."
        )
        self.how_to.setWordWrap(True)
        self.hold_bar = QProgressBar()
        self.hold_bar.setRange(0, 1000)
        self.hold_bar.setFormat("hold %v")
        self.hold_bar.setTextVisible(True)
        self.motion = QLabel("")
        self.motion.setWordWrap(True)
        self.chips: dict[str, QLabel] = {}
        chips = QHBoxLayout()
        chips.setSpacing(4)
        for face in FACE_ORDER:
            chip = QLabel(face_label(face)[0])
            chip.setAlignment(Qt.AlignmentFlag.AlignCenter)
            chip.setMinimumWidth(52)
            self.chips[face] = chip
            chips.addWidget(chip)
        self.samples = QLabel("")
        self.samples.setStyleSheet(f"color: {theme.VERDICT_COLOURS['none']};")

        guide_text = QVBoxLayout()
        guide_text.addWidget(self.headline)
        guide_text.addWidget(self.how_to)
        guide_text.addWidget(self.hold_bar)
        guide_text.addWidget(self.motion)
        guide = QHBoxLayout()
        guide.addWidget(self.picture)
        guide.addLayout(guide_text, 1)

        self.start_button = QPushButton("Start")
        self.start_button.setToolTip("Start the six-position procedure (again, from nothing)")
        self.compute_button = QPushButton("Compute now")
        self.compute_button.setToolTip(
            "Compute with what is in so far (after free slow rotation with pauses, say)"
        )
        self.save_button = QPushButton("Save…")
        self.save_button.setToolTip(
            "The calibration files (NAME-accel.json, NAME-gyro.json) and the records"
        )
        self.write_button = QPushButton("Write to unit")
        for button, signal in (
            (self.start_button, self.sig_start_requested),
            (self.compute_button, self.sig_compute_requested),
            (self.save_button, self.sig_save_requested),
            (self.write_button, self.sig_write_requested),
        ):
            button.clicked.connect(signal.emit)
        buttons = QHBoxLayout()
        for button in (self.start_button, self.compute_button, self.save_button, self.write_button):
            buttons.addWidget(button)

        self.accel_verdict = self._verdict_label()
        self.gyro_verdict = self._verdict_label()
        self.accel_figures = QLabel("")
        self.gyro_figures = QLabel("")
        self.reasons = QLabel("")
        self.reasons.setWordWrap(True)
        results = QGridLayout()
        results.addWidget(QLabel("<b>Accelerometer</b>"), 0, 0)
        results.addWidget(self.accel_verdict, 0, 1)
        for figures in (self.accel_figures, self.gyro_figures):
            figures.setAlignment(Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop)
        results.addWidget(self.accel_figures, 1, 0, 1, 2)
        results.addWidget(QLabel("<b>Gyroscope</b>"), 0, 2)
        results.addWidget(self.gyro_verdict, 0, 3)
        results.addWidget(self.gyro_figures, 1, 2, 1, 2)
        results.setColumnStretch(0, 1)
        results.setColumnStretch(2, 1)

        body = QWidget()
        layout = QVBoxLayout(body)
        layout.setContentsMargins(6, 4, 6, 4)
        layout.setSpacing(4)
        layout.addLayout(guide)
        layout.addLayout(chips)
        layout.addWidget(self.samples)
        layout.addLayout(buttons)
        layout.addLayout(results)
        layout.addWidget(self.reasons)
        layout.addStretch(1)
        self.setWidget(body)
        self.setWidgetResizable(True)
        self.setFrameShape(QFrame.Shape.NoFrame)
        self.set_writer_connected(False)
        self.refresh(None)

    @staticmethod
    def _verdict_label() -> QLabel:
        label = QLabel("–")
        label.setAlignment(Qt.AlignmentFlag.AlignCenter)
        label.setMinimumWidth(90)
        return label

    @staticmethod
    def _style_verdict(label: QLabel, key: str) -> None:
        colour = theme.VERDICT_COLOURS.get(key, theme.VERDICT_COLOURS["none"])
        label.setText(key if key != "none" else "–")
        label.setStyleSheet(
            f"background: {colour}; color: white; font-weight: 700; padding: 3px;"
            "border-radius: 3px;"
        )

    # ------------------------------------------------------------------ inputs

    def set_writer_connected(self, connected: bool) -> None:
        self._has_writer = connected
        self.write_button.setToolTip(
            "Write, read back, compare and commit on the unit" if connected else NO_WRITER_TIP
        )
        self._update_buttons()

    def set_can_write(self, can_write: bool) -> None:
        """The unit is connected and idle (a write could run)."""
        if can_write != self._can_write:
            self._can_write = can_write
            self._update_buttons()

    def _update_buttons(self) -> None:
        view = self._view
        started = bool(view and view.started)
        self.start_button.setText("Start over" if started else "Start")
        self.compute_button.setEnabled(bool(view and view.samples))
        self.save_button.setEnabled(self.result is not None)
        self.write_button.setEnabled(
            self._has_writer and self._can_write and self.result is not None
        )

    def refresh(self, view: ProcedureView | None) -> None:
        """The procedure's state; nothing is set when it did not change."""
        if view is not None and view == self._view:
            return
        self._view = view
        self._update_buttons()
        if view is None or not view.started:
            self.picture.set_face(None)
            self.headline.setText("Press Start to begin")
            self.hold_bar.setValue(0)
            self.motion.setText("Stream with “heading + raw axes” on; the unit lies on a table.")
            self._show_chips(())
            self.samples.setText("")
            return
        self._show_guide(view)
        self._show_chips(view.done, view.next_face)
        gyro = "" if view.gyro_measured else "; gyroscope not measured (tilt: fused or gyro-aided)"
        full = "; 10 min kept: compute now" if view.full else ""
        self.samples.setText(
            f"{len(view.done)} of 6 faces done · {view.samples} samples over "
            f"{view.duration_s:.0f} s{gyro}{full}"
        )

    def _show_guide(self, view: ProcedureView) -> None:
        face = view.next_face
        self.picture.set_face(face, done=view.complete)
        if face is None:
            self.headline.setText("All six faces done")
            self.how_to.setText("Computing the calibration from the holds…")
            if self.result is not None:
                self.how_to.setText("The calibration below comes from every hold.")
            self.hold_bar.setValue(1000)
            self.hold_bar.setFormat("done")
        else:
            headline, how = face_label(face)
            self.headline.setText(f"Next: {headline}")
            self.how_to.setText(
                f"{how[0].upper()}{how[1:]}; hold it still {view.hold_needed_s:g} s."
            )
            on_it = view.current_face == face and view.still
            held = view.hold_s if on_it else 0.0
            self.hold_bar.setValue(round(1000 * min(1.0, held / view.hold_needed_s)))
            self.hold_bar.setFormat(f"held {held:.1f} of {view.hold_needed_s:g} s")
        if view.still:
            self.motion.setText(
                f"still on {face_label(view.current_face)[0]}" if view.current_face else "still"
            )
            colour = theme.VERDICT_COLOURS["good"]
        else:
            self.motion.setText(view.motion or "waiting for samples…")
            colour = theme.VERDICT_COLOURS["poor"]
        self.motion.setStyleSheet(f"color: {colour};")

    def _show_chips(self, done: tuple[str, ...], next_face: str | None = None) -> None:
        for face, chip in self.chips.items():
            if face in done:
                style = f"background: {theme.VERDICT_COLOURS['good']}; color: white;"
                chip.setText("✔ " + face_label(face)[0])
            elif face == next_face:
                style = "background: #ddf4ff; border: 2px solid #0969da;"
                chip.setText(face_label(face)[0])
            else:
                style = "background: #eaeef2; color: #57606a;"
                chip.setText(face_label(face)[0])
            chip.setStyleSheet(style + " border-radius: 3px; padding: 2px;")

    def show_result(self, result: ImuResult | None) -> None:
        """The computed figures and verdicts (None: cleared)."""
        self.result = result
        self._update_buttons()
        if self._view is not None and self._view.started:
            self._show_guide(self._view)  # "computing…" becomes "the calibration below…"
        if result is None:
            for label in (self.accel_verdict, self.gyro_verdict):
                self._style_verdict(label, "none")
            self.accel_figures.setText("")
            self.gyro_figures.setText("")
            self.reasons.setText("")
            return
        self._style_verdict(self.accel_verdict, result.accel.verdict.value)
        self.accel_figures.setText(_table(accel_rows(result.accel)))
        reasons = [f"accelerometer: {r}" for r in result.accel.reasons]
        if result.gyro is not None:
            self._style_verdict(self.gyro_verdict, result.gyro.verdict.value)
            self.gyro_figures.setText(_table(gyro_rows(result.gyro)))
            reasons += [f"gyroscope: {r}" for r in result.gyro.reasons]
        else:
            self._style_verdict(self.gyro_verdict, "none")
            self.gyro_figures.setText(html.escape(result.gyro_problem))
            self.gyro_figures.setWordWrap(True)
        gravity = f"|g| = {result.gravity_mps2:.5f} m/s²" + (
            " (the site's)" if result.site else " (standard)"
        )
        self.reasons.setText("; ".join([*reasons, gravity]))

    def show_written(self, ok: bool, text: str) -> None:
        colour = theme.VERDICT_COLOURS["good" if ok else "refused"]
        self.reasons.setText(
            f"<span style='color:{colour}'>{'written' if ok else 'not written'}: "
            f"{html.escape(text)}</span>"
        )


def _table(rows: list[tuple[str, str]]) -> str:
    cells = "".join(
        f"<tr><td>{html.escape(name)}</td><td>&nbsp;<tt>{html.escape(value)}</tt></td></tr>"
        for name, value in rows
    )
    return f"<table cellspacing='0'>{cells}</table>"
