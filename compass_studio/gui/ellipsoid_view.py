"""The ellipsoid view: raw magnetometer samples and the same samples calibrated by the live fit,
as 2D projections (XY, XZ, YZ). Always shown; the optional 3D view is `ellipsoid3d_view`.

Owns `EllipsoidView`. GUI thread; `refresh(session, snapshot)` runs on the display timer and
redraws at most `REDRAW_HZ` times a second (and when a new fit arrives). Raw points lie on an
ellipsoid around the hard-iron offset V; calibrated points `Bc = W^-1 (Br - V)` should lie on a
sphere of radius B (drawn as a dashed circle in each projection).
"""

from __future__ import annotations

import logging
import time
import weakref

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget

from compass_studio.calibration import FitResult, LiveSnapshot
from compass_studio.device.livedata import recent_raw_mag_ut
from compass_studio.device.session import StreamSession
from compass_studio.gui import theme
from compass_studio.gui.plot_range import SHRINK_BELOW, RangeKeeper
from compass_studio.gui.point_cloud import PointCloudItem

log = logging.getLogger(__name__)

PROJECTIONS = ((0, 1), (0, 2), (1, 2))  # XY, XZ, YZ
#: raw samples shown (display only: the fit uses every sample it selects)
RECENT_POINTS = 600
#: full redraws per second at most; each redraw is spread over three display ticks (one
#: projection pair per tick) so no single frame carries all six scatter plots
REDRAW_HZ = 2.0
_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 181)


class SquareRange:
    """A square view (the plots are aspect-locked) that holds the points, changed only when
    they leave it or fill less than a third of it (no auto-range per redraw)."""

    def __init__(self, plot: pg.PlotItem) -> None:
        self._view_box = weakref.ref(plot.getViewBox())  # the view owns its plots, not we
        self.keeper = RangeKeeper(self._set, min_span=10.0)
        self._centre = (0.0, 0.0)
        self._shown_centre = (0.0, 0.0)

    def update(self, x: np.ndarray, y: np.ndarray, radius: float = 0.0) -> None:
        if x.size == 0:
            return
        lo_x, hi_x, lo_y, hi_y = float(x.min()), float(x.max()), float(y.min()), float(y.max())
        if radius > 0.0:  # calibrated plots always show the reference circle around 0
            lo_x, hi_x = min(lo_x, -radius), max(hi_x, radius)
            lo_y, hi_y = min(lo_y, -radius), max(hi_y, radius)
        self._centre = ((lo_x + hi_x) / 2.0, (lo_y + hi_y) / 2.0)
        half = max(hi_x - lo_x, hi_y - lo_y) / 2.0
        current = self.keeper.range
        if current is not None:  # still inside the square around the old centre?
            c_x, c_y = self._shown_centre
            h = (current[1] - current[0]) / 2.0
            inside = c_x - h <= lo_x and hi_x <= c_x + h and c_y - h <= lo_y and hi_y <= c_y + h
            if inside and half >= SHRINK_BELOW * h:
                return
            self.keeper.reset()
        self.keeper.update(-half, half)

    def _set(self, lo: float, hi: float) -> None:
        self._shown_centre = self._centre
        c_x, c_y = self._centre
        view_box = self._view_box()
        if view_box is not None:
            view_box.setRange(xRange=(c_x + lo, c_x + hi), yRange=(c_y + lo, c_y + hi), padding=0)

    def reset(self) -> None:
        self.keeper.reset()


class EllipsoidView(QWidget):
    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.graphics = pg.GraphicsLayoutWidget()
        self.raw_plots: list[pg.PlotItem] = []
        self.cal_plots: list[pg.PlotItem] = []
        self.raw_points: list[PointCloudItem] = []
        self.cal_points: list[PointCloudItem] = []
        self.centre_marks: list[pg.PlotDataItem] = []
        self.circles: list[pg.PlotDataItem] = []
        self.points_drawn = 0
        self.calibrated_drawn = 0
        self._last_draw_s = 0.0
        self._last_sequence = -1
        self._pending: list[int] = []
        self._raw = np.empty((0, 3))
        self._fit: FitResult | None = None
        self._cal: np.ndarray | None = None
        for col, (i, j) in enumerate(PROJECTIONS):
            a, b = theme.AXIS_NAMES[i], theme.AXIS_NAMES[j]
            raw = self.graphics.addPlot(row=0, col=col, title=f"raw Br, {a}{b}")
            theme.style_plot(raw, f"B{b.lower()}", "µT", f"B{a.lower()}", "µT")
            raw.setAspectLocked(True)
            self.raw_points.append(PointCloudItem(theme.RAW_COLOUR))
            raw.addItem(self.raw_points[-1])
            self.centre_marks.append(
                raw.plot(
                    pen=None,
                    symbol="+",
                    symbolSize=16,
                    symbolPen=pg.mkPen("#cf222e", width=2),
                    symbolBrush=None,
                )
            )
            cal = self.graphics.addPlot(row=1, col=col, title=f"calibrated Bc, {a}{b}")
            theme.style_plot(cal, f"B{b.lower()}", "µT", f"B{a.lower()}", "µT")
            cal.setAspectLocked(True)
            self.circles.append(
                cal.plot(
                    pen=pg.mkPen(theme.REFERENCE_COLOUR, width=1.5, style=Qt.PenStyle.DashLine)
                )
            )
            self.cal_points.append(PointCloudItem(theme.CALIBRATED_COLOUR))
            cal.addItem(self.cal_points[-1])
            self.raw_plots.append(raw)
            self.cal_plots.append(cal)
            raw.disableAutoRange()
            cal.disableAutoRange()
        self._raw_ranges = [SquareRange(plot) for plot in self.raw_plots]
        self._cal_ranges = [SquareRange(plot) for plot in self.cal_plots]
        self._caption_text = (
            "Blue: raw samples (an ellipsoid around the hard-iron offset V, red +). "
            "Green: the same samples calibrated, Bc = W⁻¹ (Br − V); "
            "dashed: the fitted field magnitude B."
        )
        self.caption = QLabel(self._caption_text)
        self.caption.setWordWrap(True)
        self.caption.setStyleSheet("color: #57606a;")
        self.fit_label = QLabel("no fit yet: stream with raw axes and turn the unit")
        self.fit_label.setStyleSheet("font-weight: 600;")
        self.fit_label.setWordWrap(True)

        row = QHBoxLayout()
        row.addWidget(self.graphics, 1)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.fit_label)
        layout.addLayout(row, 1)
        layout.addWidget(self.caption)

    def refresh(self, session: StreamSession | None, snapshot: LiveSnapshot | None) -> None:
        if session is None:
            return
        if self._pending:  # finish the redraw in progress: one projection pair per tick
            self._draw_projection(self._pending.pop(0))
            return
        now = time.monotonic()
        sequence = snapshot.sequence if snapshot else 0
        if now - self._last_draw_s < 1.0 / REDRAW_HZ and sequence == self._last_sequence:
            return
        self._last_draw_s, self._last_sequence = now, sequence
        raw = recent_raw_mag_ut(session, RECENT_POINTS)
        raw = raw[np.all(np.isfinite(raw), axis=1)]
        fit: FitResult | None = snapshot.report.fit if snapshot else None
        self._raw = raw
        self._fit = fit if raw.shape[0] else None
        self._cal = self._fit.apply(raw) if self._fit is not None else None
        self.points_drawn = int(raw.shape[0])
        self.calibrated_drawn = 0 if self._cal is None else int(self._cal.shape[0])
        self._show_label(snapshot, self._fit)
        self._pending = [1, 2]
        self._draw_projection(0)

    def _draw_projection(self, k: int) -> None:
        i, j = PROJECTIONS[k]
        raw, fit, cal = self._raw, self._fit, self._cal
        self.raw_points[k].setData(raw[:, i], raw[:, j])
        self._raw_ranges[k].update(raw[:, i], raw[:, j])
        if fit is None or cal is None:
            for item in (self.cal_points[k], self.circles[k], self.centre_marks[k]):
                item.setData([], [])
            return
        v = fit.offset
        self.cal_points[k].setData(cal[:, i], cal[:, j])
        self.circles[k].setData(fit.field_ut * np.cos(_CIRCLE), fit.field_ut * np.sin(_CIRCLE))
        self.centre_marks[k].setData([v[i]], [v[j]])
        self._cal_ranges[k].update(cal[:, i], cal[:, j], radius=fit.field_ut)

    def _show_label(self, snapshot: LiveSnapshot | None, fit: FitResult | None) -> None:
        if snapshot is None:
            self.fit_label.setText("no fit yet: stream with raw axes and turn the unit")
        elif fit is None:
            self.fit_label.setText(
                f"refit #{snapshot.sequence}: no fit ({snapshot.report.verdict.value}) - "
                f"{snapshot.samples_kept} samples kept"
            )
        else:
            v = fit.offset
            self.fit_label.setText(
                f"refit #{snapshot.sequence}: {int(fit.model)}-parameter fit, "
                f"{snapshot.report.verdict.value}; V = ({v[0]:.1f}, {v[1]:.1f}, {v[2]:.1f}) µT, "
                f"B = {fit.field_ut:.1f} µT, {fit.sample_count} samples"
            )

    def set_gl_note(self, text: str) -> None:
        self.caption.setText(self._caption_text + " " + text)

    def reset_view(self) -> None:
        """Undo mouse zoom and pan: the next redraw frames the points again."""
        for keeper in (*self._raw_ranges, *self._cal_ranges):
            keeper.reset()
        self._last_draw_s = 0.0
        self._last_sequence = -1

    def clear(self) -> None:
        for item in (*self.raw_points, *self.cal_points, *self.circles, *self.centre_marks):
            item.setData([], [])
        self.points_drawn = self.calibrated_drawn = 0
        self._last_sequence = -1
        self._pending = []
        for keeper in (*self._raw_ranges, *self._cal_ranges):
            keeper.reset()
        self.fit_label.setText("no fit yet: stream with raw axes and turn the unit")
