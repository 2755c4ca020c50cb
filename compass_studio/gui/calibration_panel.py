"""The calibration panel: verdict, every quality figure against its gate, reasons with hints,
the model with its coefficients, Write to unit (with each write-back step shown) and Export.

Owns `CalibrationPanel` and the pure helpers `figure_rows()` and `grade()`. GUI thread;
`refresh(snapshot, can_write)` runs on the display timer (redraws when a new refit arrived);
button presses leave as signals (`sig_write_requested`, `sig_export_requested`,
`sig_reset_requested`), the write-back's answer comes in through `show_writeback()`.
"""

from __future__ import annotations

import html
import math
import time
from dataclasses import dataclass

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QBrush, QColor
from PySide6.QtWidgets import (
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QScrollArea,
    QSizePolicy,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from compass_studio.calibration import (
    DEFAULT_GATES,
    FitModel,
    Gates,
    LiveSnapshot,
    QualityReport,
    grade,
)
from compass_studio.device.writeback import WriteBackReport
from compass_studio.gui import theme

MODEL_NAMES = {
    FitModel.HARD_IRON: "4 parameters (hard iron V, field B; W⁻¹ = I)",
    FitModel.DIAGONAL: "7 parameters (V, diagonal W⁻¹, B)",
    FitModel.ELLIPSOID: "10 parameters (V, symmetric W⁻¹, B)",
}
#: figure table and verdict updates per second at most (refits come faster at high rates)
REDRAW_HZ = 2.0
#: the figure table grows with its rows up to this height, then scrolls
TABLE_MAX_HEIGHT_PX = 260

STEP_NAMES = {
    "encode": "encode",
    "mtu": "check MTU",
    "write": "write",
    "read_back": "read back",
    "compare": "compare",
    "commit": "commit to NVM",
    "status": "check unit status",
    "discard": "discard (reload stored)",
}


@dataclass(frozen=True)
class FigureRow:
    name: str
    value: str
    gate: str
    grade: str  # "good", "acceptable", "poor", "refused" or "" (not graded)


def _f(value: float | None, spec: str = ".2f") -> str:
    return "n/a" if value is None or not math.isfinite(value) else format(value, spec)


def figure_rows(report: QualityReport, gates: Gates = DEFAULT_GATES) -> list[FigureRow]:
    """Every quality figure of `report` with its gate, as table rows."""
    f = report.figures
    model = report.fit.model if report.fit else FitModel.HARD_IRON
    need = gates.min_samples[model]
    heading_limit = gates.heading_error_deg
    rows = [
        # the verdict's figure first: how wrong the heading is predicted to be (95 %)
        FigureRow(
            "heading error",
            f"{_f(f.predicted_heading_error_deg)}°, RMS {_f(f.predicted_heading_rms_deg)}°",
            f"good ≤ {heading_limit.good_enter:g}°, ok ≤ {heading_limit.acceptable_enter:g}°",
            grade(f.predicted_heading_error_deg, heading_limit),
        ),
        FigureRow(
            "samples kept",
            str(f.sample_count),
            f"≥ {need} for model {int(model)}",
            "good" if f.sample_count >= need else "refused",
        ),
    ]
    for name, value, limit, unit in (
        ("coverage gaps", f.gaps_pct, gates.gaps_pct, "%"),
        ("variance of |B|", f.variance_pct, gates.variance_pct, "%"),
        ("wobble", f.wobble_pct, gates.wobble_pct, "%"),
        ("fit error", f.fit_error_pct, gates.fit_error_pct, "%"),
        ("RMS residual", f.rms_residual_ut, gates.rms_residual_ut, "µT"),
    ):
        rows.append(
            FigureRow(
                name,
                f"{_f(value)} {unit}",
                f"good ≤ {limit.good_enter:g}, ok ≤ {limit.acceptable_enter:g}",
                grade(value, limit),
            )
        )
    in_range = gates.field_min_ut <= f.field_ut <= gates.field_max_ut
    field_grade = "good" if in_range else "refused"
    field_gate = f"{gates.field_min_ut:g}-{gates.field_max_ut:g} µT"
    field_value = f"{_f(f.field_ut, '.1f')} µT"
    if f.expected_field_ut is not None:
        field_value += f" (WMM {f.expected_field_ut:.1f})"
        field_gate += f", ±{gates.field_model_tolerance_pct:g} % of WMM"
        if f.field_deviation_pct is not None and abs(f.field_deviation_pct) > (
            gates.field_model_tolerance_pct
        ):
            field_grade = "refused"
    rows.append(FigureRow("field B", field_value, field_gate, field_grade if report.fit else ""))
    dip_value = f"{_f(f.dip_deg, '.1f')}°"
    dip_grade = ""
    if f.expected_inclination_deg is not None:
        dip_value += f" (WMM {f.expected_inclination_deg:.1f}°)"
        if f.dip_deg is not None:
            dip_grade = grade(abs(f.dip_deg - f.expected_inclination_deg), gates.dip_deviation_deg)
    rows.append(
        FigureRow(
            "dip angle", dip_value, f"±{gates.dip_deviation_deg.good_enter:g}° of WMM", dip_grade
        )
    )
    diag_ok = (
        gates.soft_iron_diagonal_min <= f.soft_iron_diagonal_min
        and f.soft_iron_diagonal_max <= gates.soft_iron_diagonal_max
        and f.soft_iron_offdiagonal_max < gates.soft_iron_offdiagonal_max
    )
    rows.append(
        FigureRow(
            "soft iron W⁻¹",
            f"diag {f.soft_iron_diagonal_min:.3f}-{f.soft_iron_diagonal_max:.3f}, "
            f"off {f.soft_iron_offdiagonal_max:.3f}",
            f"diag {gates.soft_iron_diagonal_min:g}-{gates.soft_iron_diagonal_max:g}, "
            f"off < {gates.soft_iron_offdiagonal_max:g}",
            ("good" if diag_ok else "refused") if report.fit else "",
        )
    )
    sat = 100.0 * f.saturated_fraction
    axes = f" ({', '.join(f.saturated_axes)})" if f.saturated_axes else ""
    rows.append(
        FigureRow(
            "saturated samples",
            f"{sat:.1f} %{axes}",
            f"< {100 * gates.refuse_saturated_fraction:g} %",
            "good" if f.saturated_fraction <= gates.refuse_saturated_fraction else "refused",
        )
    )
    return rows


def coefficients_html(report: QualityReport) -> str:
    fit = report.fit
    if fit is None:
        return "<i>no fit</i>"
    v = fit.offset_ut
    w = fit.soft_iron_inverse
    lines = [
        f"<b>{html.escape(MODEL_NAMES.get(fit.model, str(int(fit.model))))}</b>",
        "<tt>Bc = W⁻¹ (Br − V)</tt>, |Bc| = B",
        f"<tt>V&nbsp;&nbsp;&nbsp;= [{v[0]:8.2f} {v[1]:8.2f} {v[2]:8.2f}] µT</tt>",
    ]
    for i, row in enumerate(w):
        label = "W⁻¹ =" if i == 0 else "&nbsp;" * 5
        lines.append(f"<tt>{label} [{row[0]:8.4f} {row[1]:8.4f} {row[2]:8.4f}]</tt>")
    lines.append(f"<tt>B&nbsp;&nbsp;&nbsp;= {fit.field_ut:.2f} µT</tt>")
    return "<br>".join(lines)


class CalibrationPanel(QWidget):
    sig_write_requested = Signal()
    sig_export_requested = Signal()
    sig_reset_requested = Signal()
    sig_resolve_requested = Signal(bool)  # True: write again and commit; False: discard

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._sequence = -1
        self._shown_rows: list[FigureRow] = []
        self._verdict_key = ""
        self._next_refresh_s = 0.0
        self.howto = QLabel(
            "1. Start a stream with raw axes. 2. Turn the unit slowly through every orientation "
            "until the map is green and the verdict GOOD. 3. Write to unit: it is written, read "
            "back, compared and committed."
        )
        self.howto.setWordWrap(True)
        self.howto.setStyleSheet("color: #57606a;")
        self.verdict = QLabel("COLLECTING SAMPLES")
        self.verdict.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self._set_verdict_style("none")
        self.ready = QLabel("Nothing to write yet.")
        self.ready.setWordWrap(True)
        self.table = QTableWidget(0, 3)
        self.table.setHorizontalHeaderLabels(["figure", "value", "gate"])
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.setSelectionMode(QTableWidget.SelectionMode.NoSelection)
        header = self.table.horizontalHeader()
        header.setSectionResizeMode(0, QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(1, QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        self.table.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.table.setWordWrap(True)
        self.table.setMinimumHeight(90)
        self.reasons = QLabel("")
        self.reasons.setWordWrap(True)
        self.reasons.setTextFormat(Qt.TextFormat.RichText)
        self.model = QLabel("<i>no fit</i>")
        self.model.setTextFormat(Qt.TextFormat.RichText)
        self.write_button = QPushButton("Write to unit")
        self.write_button.setToolTip(
            "Write the accepted calibration, read it back, compare, commit it to the unit's "
            "non-volatile memory and check the unit's status"
        )
        self.export_button = QPushButton("Export JSON…")
        self.reset_button = QPushButton("Restart")
        self.reset_button.setToolTip("Forget the samples and fits and collect again")
        self.write_button.clicked.connect(self.sig_write_requested)
        self.export_button.clicked.connect(self.sig_export_requested)
        self.reset_button.clicked.connect(self.sig_reset_requested)
        self.steps = QLabel("")
        self.steps.setWordWrap(True)
        self.steps.setTextFormat(Qt.TextFormat.RichText)
        self.steps.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.unresolved = QLabel("")
        self.unresolved.setWordWrap(True)
        self.unresolved.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.unresolved.setStyleSheet("color: #9a6700; font-weight: 600;")
        self.commit_button = QPushButton("Write again and commit")
        self.discard_button = QPushButton("Discard")
        self.commit_button.clicked.connect(lambda: self.sig_resolve_requested.emit(True))
        self.discard_button.clicked.connect(lambda: self.sig_resolve_requested.emit(False))
        self.unresolved_box = QWidget()
        unresolved_layout = QVBoxLayout(self.unresolved_box)
        unresolved_layout.setContentsMargins(0, 0, 0, 0)
        unresolved_layout.addWidget(self.unresolved)
        resolve_buttons = QHBoxLayout()
        resolve_buttons.addWidget(self.commit_button)
        resolve_buttons.addWidget(self.discard_button)
        unresolved_layout.addLayout(resolve_buttons)
        self.unresolved_box.setVisible(False)
        buttons = QHBoxLayout()
        buttons.addWidget(self.write_button)
        buttons.addWidget(self.export_button)
        buttons.addWidget(self.reset_button)
        # The verdict, the buttons and the write-back steps come first so they are visible
        # without scrolling on a 1366x768 screen; the figures, reasons and model are tabs.
        self.details = QTabWidget()
        self.details.addTab(self.table, "Figures")
        why = QScrollArea()
        why_page = QWidget()
        why_layout = QVBoxLayout(why_page)
        why_layout.addWidget(self.reasons)
        why_layout.addWidget(self.howto)
        why_layout.addStretch(1)
        why.setWidget(why_page)
        why.setWidgetResizable(True)
        self.details.addTab(why, "Why")
        model_page = QScrollArea()
        model_page.setWidget(self.model)
        model_page.setWidgetResizable(True)
        self.details.addTab(model_page, "Model")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.verdict)
        layout.addWidget(self.ready)
        layout.addLayout(buttons)
        layout.addWidget(self.steps)
        layout.addWidget(self.unresolved_box)
        layout.addWidget(self.details, 1)
        self.write_button.setEnabled(False)

    def _fit_table_height(self) -> None:
        height = self.table.horizontalHeader().height() + 2 * self.table.frameWidth()
        height += sum(self.table.rowHeight(r) for r in range(self.table.rowCount()))
        self.table.setMinimumHeight(min(max(90, height + 2), TABLE_MAX_HEIGHT_PX))

    def _set_verdict_style(self, key: str) -> None:
        if key == self._verdict_key:  # a style sheet change re-polishes the widget: not per refit
            return
        self._verdict_key = key
        colour = theme.VERDICT_COLOURS.get(key, theme.VERDICT_COLOURS["none"])
        self.verdict.setStyleSheet(
            f"background: {colour}; color: white; font-size: 15pt; font-weight: 700;"
            "padding: 6px; border-radius: 4px;"
        )

    def refresh(self, snapshot: LiveSnapshot | None, can_write: bool) -> None:
        accepted = snapshot.accepted if snapshot else None
        self.write_button.setEnabled(bool(can_write and accepted is not None))
        sequence = snapshot.sequence if snapshot else 0
        now_s = time.monotonic()
        if sequence == self._sequence or (snapshot is not None and now_s < self._next_refresh_s):
            return
        self._sequence = sequence
        self._next_refresh_s = now_s + 1.0 / REDRAW_HZ
        if snapshot is None:
            self.show_report(None, None)
            return
        self.show_report(snapshot.report, accepted, sequence=snapshot.sequence)

    def show_report(
        self, report: QualityReport | None, accepted: QualityReport | None, *, sequence: int = 0
    ) -> None:
        if report is None:
            self.verdict.setText("COLLECTING SAMPLES")
            self._set_verdict_style("none")
            self.table.setRowCount(0)
            self._shown_rows = []
            self.reasons.setText(
                "Start a stream with raw axes and move the unit in a slow figure-eight."
            )
            self.model.setText("<i>no fit</i>")
            self.ready.setText("Nothing to write yet.")
            return
        key = report.verdict.value
        self.verdict.setText(f"{key.upper()}  (refit #{sequence})")
        self._set_verdict_style(key)
        rows = figure_rows(report)
        if rows != self._shown_rows:
            self._shown_rows = rows
            self._fill_table(rows)
        if report.reasons:
            items = []
            for reason in report.reasons:
                hint = f"<br>&nbsp;&nbsp;→ <i>{html.escape(reason.hint)}</i>" if reason.hint else ""
                items.append(f"• {html.escape(reason.message)}{hint}")
            self.reasons.setText("<b>Why:</b><br>" + "<br>".join(items))
        else:
            self.reasons.setText("<b>Why:</b> every figure is within its good gate.")
        self.model.setText(coefficients_html(report))
        if accepted is not None and accepted.fit is not None:
            self.ready.setText(
                f"Ready to write: a {accepted.verdict.value} {int(accepted.fit.model)}-parameter "
                f"fit: heading within {_f(accepted.figures.predicted_heading_error_deg)}° "
                f"(predicted, 95 %), fit error {accepted.figures.fit_error_pct:.2f} %."
            )
        else:
            self.ready.setText("Nothing to write yet: only good or acceptable fits are written.")

    def _fill_table(self, rows: list[FigureRow]) -> None:
        """Change only the cells whose text or grade changed; resize only for new rows."""
        new_count = len(rows) != self.table.rowCount()
        self.table.setRowCount(len(rows))
        for r, row in enumerate(rows):
            for c, text in enumerate((row.name, row.value, row.gate)):
                item = self.table.item(r, c)
                if item is None:
                    item = QTableWidgetItem(text)
                    self.table.setItem(r, c, item)
                elif item.text() != text:
                    item.setText(text)
                if c == 1 and item.toolTip() != row.grade:
                    colour = theme.VERDICT_COLOURS.get(row.grade, theme.VERDICT_COLOURS["none"])
                    item.setForeground(pg_colour(colour))
                    item.setToolTip(row.grade)
        if new_count:
            self.table.resizeRowsToContents()
            self._fit_table_height()

    def show_unresolved(self, text: str) -> None:
        """An interrupted write-back: what the unit runs now and the Commit/Discard choice
        ('' hides it)."""
        self.unresolved.setText(text)
        self.unresolved_box.setVisible(bool(text))

    def show_writeback(self, report: WriteBackReport | None, *, running: bool = False) -> None:
        if running:
            self.steps.setText(
                "<b>Writing…</b> write → read back → compare → commit → check status"
            )
            return
        if report is None:
            self.steps.setText("")
            return
        lines = []
        for step in report.steps:
            mark = (
                f"<span style='color:{theme.VERDICT_COLOURS['good']}'>✔</span>"
                if step.ok
                else f"<span style='color:{theme.VERDICT_COLOURS['refused']}'>✘</span>"
            )
            name = STEP_NAMES.get(step.name, step.name)
            lines.append(
                f"{mark} <b>{html.escape(name)}</b>: {html.escape(step.message)} "
                f"<span style='color:#57606a'>({1000 * step.elapsed_s:.0f} ms)</span>"
            )
        head = (
            "<b>Written and confirmed.</b>"
            if report.ok
            else "<b style='color:#cf222e'>Not written.</b>"
        )
        self.steps.setText(head + "<br>" + "<br>".join(lines))

    def clear(self) -> None:
        self._sequence = -1
        self.show_report(None, None)


def pg_colour(colour: str) -> QBrush:
    return QBrush(QColor(colour))
