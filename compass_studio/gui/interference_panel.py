"""The interference panel (QA): calibrated |B| and dip angle against the expected values over
the last seconds, flagged segments shaded, and the spectrum of |B| with its peak.

Owns `InterferencePanel`. GUI thread; `refresh(report)` runs on the display timer and redraws
when the controller published a new `InterferenceReport` (computed on an executor, about once a
second, with the accepted calibration).
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from compass_studio.calibration import InterferenceReport
from compass_studio.calibration.interference import DIP_TOLERANCE_DEG, FIELD_TOLERANCE_UT
from compass_studio.device.livedata import peak_decimate
from compass_studio.gui import theme

MAX_SEGMENTS_SHOWN = 12
DIP_TITLE = "Dip angle (field below horizontal)"
#: the dip needs gravity alone on the accelerometer: while the unit moves there is none to plot
DIP_TITLE_MOVING = DIP_TITLE + ": measured only while the unit is still, not in this window"


#: points per curve drawn at most (display only)
MAX_DISPLAY_POINTS = 1200


class InterferencePanel(QWidget):
    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.report: InterferenceReport | None = None
        self.summary = QLabel(
            "Waiting for a calibration (an accepted live fit, or one stored on the unit): "
            "interference is judged on calibrated |B|."
        )
        self.summary.setWordWrap(True)
        self.summary.setStyleSheet("font-weight: 600;")
        self.graphics = pg.GraphicsLayoutWidget()
        self.field_plot = self.graphics.addPlot(row=0, col=0, title="Field magnitude |Bc|")
        theme.style_plot(self.field_plot, "|B|", "µT", "time", "s")
        self.dip_plot = self.graphics.addPlot(row=1, col=0, title=DIP_TITLE)
        self._dip_title = DIP_TITLE
        theme.style_plot(self.dip_plot, "dip", "°", "time", "s")
        self.dip_plot.setXLink(self.field_plot)
        self.spectrum_plot = self.graphics.addPlot(row=2, col=0, title="Spectrum of |B|")
        theme.style_plot(self.spectrum_plot, "PSD", "dB re 1 µT²/Hz", "frequency", "Hz")
        dash = pg.mkPen(theme.REFERENCE_COLOUR, width=1.5, style=Qt.PenStyle.DashLine)
        self.field_curve = self.field_plot.plot(pen=theme.pen(theme.CALIBRATED_COLOUR))
        self.field_expected = pg.InfiniteLine(
            angle=0, pen=dash, label="expected", labelOpts={"position": 0.93, "color": "#57606a"}
        )
        self.field_plot.addItem(self.field_expected)
        self.band_hi = pg.InfiniteLine(angle=0, pen=pg.mkPen("#d4a72c", width=1))
        self.band_lo = pg.InfiniteLine(angle=0, pen=pg.mkPen("#d4a72c", width=1))
        self.field_plot.addItem(self.band_hi)
        self.field_plot.addItem(self.band_lo)
        self.dip_curve = self.dip_plot.plot(pen=theme.pen(theme.RAW_COLOUR))
        self.dip_expected = pg.InfiniteLine(
            angle=0, pen=dash, label="expected", labelOpts={"position": 0.93, "color": "#57606a"}
        )
        self.dip_plot.addItem(self.dip_expected)
        self.spectrum_curve = self.spectrum_plot.plot(pen=theme.pen("#6e40c9"))
        self.peak_line = pg.InfiniteLine(
            angle=90, pen=pg.mkPen("#cf222e", width=1), label="peak", labelOpts={"position": 0.9}
        )
        self.spectrum_plot.addItem(self.peak_line)
        self._regions: list[tuple[pg.LinearRegionItem, pg.LinearRegionItem]] = []
        for _ in range(MAX_SEGMENTS_SHOWN):
            pair = []
            for plot in (self.field_plot, self.dip_plot):
                region = pg.LinearRegionItem(
                    brush=pg.mkBrush(theme.FLAG_COLOUR), pen=pg.mkPen(None), movable=False
                )
                region.setVisible(False)
                plot.addItem(region)
                pair.append(region)
            self._regions.append((pair[0], pair[1]))
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.summary)
        layout.addWidget(self.graphics, 1)

    @property
    def segments_shown(self) -> int:
        return sum(1 for a, _ in self._regions if a.isVisible())

    def refresh(self, report: InterferenceReport | None) -> None:
        if report is self.report:
            return
        self.report = report
        if report is None or report.t_s.size == 0:
            self.clear()
            return
        t = report.t_s - report.t_s[-1]
        self.field_curve.setData(*peak_decimate(t, report.field_ut, MAX_DISPLAY_POINTS))
        dip = report.dip_deg
        finite = np.isfinite(dip)
        self.dip_curve.setData(*peak_decimate(t[finite], dip[finite], MAX_DISPLAY_POINTS))
        self._set_dip_title(DIP_TITLE if finite.any() else DIP_TITLE_MOVING)
        exp_b = report.expected_field_ut
        self.field_expected.setValue(exp_b)
        self.band_hi.setValue(exp_b + FIELD_TOLERANCE_UT)
        self.band_lo.setValue(exp_b - FIELD_TOLERANCE_UT)
        if report.expected_dip_deg is not None:
            self.dip_expected.setValue(report.expected_dip_deg)
            self.dip_expected.setVisible(True)
        else:
            self.dip_expected.setVisible(False)
        segs = report.segments[-MAX_SEGMENTS_SHOWN:]
        t_end = report.t_s[-1]
        for k, (a, b) in enumerate(self._regions):
            if k < len(segs):
                rng = (segs[k].start_s - t_end, segs[k].end_s - t_end)
                for region in (a, b):
                    region.setRegion(rng)
                    region.setVisible(True)
            else:
                a.setVisible(False)
                b.setVisible(False)
        f, p = report.spectrum_hz, report.spectrum_power
        ok = (f > 0) & (p > 0)
        self.spectrum_curve.setData(f[ok], 10.0 * np.log10(p[ok]))
        if report.peak_frequency_hz is not None:
            self.peak_line.setValue(report.peak_frequency_hz)
            self.peak_line.setVisible(True)
        else:
            self.peak_line.setVisible(False)
        peak = (
            f"spectral peak {report.peak_frequency_hz:.2f} Hz"
            if report.peak_frequency_hz is not None
            else "no spectral peak"
        )
        dip_text = (
            f", dip expected {report.expected_dip_deg:.1f}°"
            if report.expected_dip_deg is not None
            else ""
        )
        if report.segments:
            worst_b = max(seg.max_field_deviation_ut for seg in report.segments)
            dips = [
                seg.max_dip_deviation_deg
                for seg in report.segments
                if seg.max_dip_deviation_deg is not None
            ]
            causes = []
            if worst_b > FIELD_TOLERANCE_UT:
                causes.append(f"|B| up to {worst_b:.1f} µT off")
            if dips and max(dips) > DIP_TOLERANCE_DEG:
                causes.append(f"dip up to {max(dips):.1f}° off")
            cause = " and ".join(causes) or "short excursions"
            note = (
                " (|B| is steady: a dip-only flag while the unit moves is usually its "
                "acceleration, not a magnetic disturbance; inspect with the unit still)"
                if worst_b <= FIELD_TOLERANCE_UT
                else ""
            )
            verdict = (
                f"<span style='color:#cf222e'>FLAGGED: {len(report.segments)} segment(s), "
                f"{100 * report.flagged_fraction:.0f} % of the last {-t[0]:.0f} s: "
                f"{cause}</span><span style='font-weight:400'>{note}</span>"
            )
        else:
            verdict = (
                f"<span style='color:#1a7f37'>No interference in the last {-t[0]:.0f} s</span>"
            )
        self.summary.setText(
            f"{verdict}<br><span style='font-weight:400'>|B| expected {exp_b:.1f} µT "
            f"(±{FIELD_TOLERANCE_UT:g} µT){dip_text} (±{DIP_TOLERANCE_DEG:g}°); {peak}</span>"
        )

    def _set_dip_title(self, title: str) -> None:
        if title != self._dip_title:  # a title change relays the plot out: only on change
            self._dip_title = title
            self.dip_plot.setTitle(title)

    @property
    def dip_title(self) -> str:
        return self._dip_title

    def clear(self) -> None:
        self.report = None
        self._set_dip_title(DIP_TITLE)
        for curve in (self.field_curve, self.dip_curve, self.spectrum_curve):
            curve.setData([], [])
        for a, b in self._regions:
            a.setVisible(False)
            b.setVisible(False)
        self.summary.setText(
            "Waiting for a calibration (an accepted live fit, or one stored on the unit): "
            "interference is judged on calibrated |B|."
        )
