"""The heading view: the unit's heading over the last seconds, a large readout and a compass
rose, against magnetic or true north (`north.NorthReference`).

Owns `HeadingPlot`. GUI thread; `refresh(session)` is called by the main window's display
timer and draws with `setData` on fixed-size arrays from `livedata.heading_series`.
"""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget

from compass_studio.device.link_health import LinkHealth
from compass_studio.device.livedata import heading_series, peak_decimate
from compass_studio.device.session import StreamSession
from compass_studio.gui import theme
from compass_studio.gui.compass_rose import CompassRose
from compass_studio.gui.north import NorthReference

CAPTION = "x axis, clockwise from magnetic north"
#: the caption's tooltip: what the plot's grey line means
CAPTION_TIP = "heading of the x axis; grey line under 0°: samples without a valid heading"
NO_HEADING = (
    "the unit sends no valid heading yet: not calibrated, field invalid or sensor saturated. "
    "Move it in a figure-eight."
)
READOUT_STYLE = "font-size: 24pt; font-weight: 600;"
READOUT_STALE_STYLE = "font-size: 24pt; font-weight: 600; color: #8c959f;"
#: points drawn at most (about the plot's width in pixels); every sample stays in the ring
MAX_DISPLAY_POINTS = 1200
#: where samples without a valid heading are marked (deg: just under the 0° line)
NO_HEADING_RUG_DEG = -12.0
COMPASS_POINTS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")


def compass_point(heading_deg: float) -> str:
    return COMPASS_POINTS[int(((heading_deg % 360.0) + 22.5) // 45.0) % 8]


class HeadingPlot(QWidget):
    """Heading (deg, 0-360, clockwise from magnetic north) against time (s, newest at 0)."""

    def __init__(self, window_s: float = 20.0, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.window_s = window_s
        self.north = NorthReference()
        self.rose = CompassRose()
        self.points_drawn = 0
        self.readout = QLabel("---.-°")
        self.readout.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.readout.setStyleSheet(READOUT_STYLE)
        self._readout_text = "---.-°"
        self._rug_shown = False  # the no-heading rug has points (clear it when they leave)
        self._caption_text = CAPTION
        self._stale_text = ""
        self.stale_label = QLabel("")
        self.stale_label.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.stale_label.setStyleSheet("color: #cf222e; font-weight: 600;")
        self.stale_label.setVisible(False)
        self.readout.setMinimumWidth(215)
        # opaque (its own background): a new heading repaints the label, not its parents
        self.readout.setAutoFillBackground(True)
        self.caption = QLabel(CAPTION)
        self.caption.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.caption.setWordWrap(True)
        self.caption.setStyleSheet("color: #57606a;")
        self.caption.setToolTip(CAPTION_TIP)
        side = QVBoxLayout()
        side.addStretch(1)
        side.addWidget(self.readout)
        side.addWidget(self.stale_label)
        side.addWidget(self.rose, 0, Qt.AlignmentFlag.AlignHCenter)
        side.addWidget(self.caption)
        side.addStretch(1)

        self.plot_widget = pg.PlotWidget()
        plot = self.plot_widget.getPlotItem()
        theme.style_plot(plot, "heading", "°", "time", "s")
        plot.setTitle("Heading (magnetic)", size="10pt")
        self._plot_item = plot
        plot.setYRange(0.0, 360.0, padding=0.06)
        plot.setXRange(-window_s, 0.0, padding=0.01)
        plot.setMouseEnabled(x=True, y=True)  # wheel zooms, drag pans; reset_view goes back
        plot.hideButtons()
        plot.getAxis("left").setTicks(
            [
                [
                    (v, f"{v} {p}")
                    for v, p in ((0, "N"), (90, "E"), (180, "S"), (270, "W"), (360, "N"))
                ]
            ]
        )
        # a cosmetic 1 px pen: Qt draws wider pens many times slower
        # plain curve items: PlotDataItem's extra processing per update is not needed here
        self.curve = pg.PlotCurveItem(pen=theme.pen(theme.HEADING_COLOUR, 1.0))
        self.no_heading_curve = pg.PlotCurveItem(pen=theme.pen(theme.REFERENCE_COLOUR, 1.0))
        plot.addItem(self.curve)
        plot.addItem(self.no_heading_curve)
        plot.disableAutoRange()
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(side)
        layout.addWidget(self.plot_widget, 1)

    def show_health(self, health: LinkHealth) -> None:
        """Grey the readout and say how old it is when no fresh data arrives."""
        stale = health.stale_text()
        if stale == self._stale_text:
            return
        self.rose.show_heading(
            self.rose.heading_deg, stale=bool(stale), north_label=self.north.label
        )
        self._stale_text = stale
        self.readout.setStyleSheet(READOUT_STALE_STYLE if stale else READOUT_STYLE)
        self.stale_label.setText(stale)
        self.stale_label.setVisible(bool(stale))

    def painted_widgets(self) -> tuple[QWidget, ...]:
        """The always-visible widgets whose paints count as display frames."""
        return (self.readout, self.plot_widget.viewport())

    def set_window_s(self, window_s: float) -> None:
        """Show the last `window_s` seconds (the ring holds at least two minutes)."""
        self.window_s = window_s
        self.reset_view()

    def reset_view(self) -> None:
        """Undo mouse zoom and pan: the whole window, 0-360°."""
        self._plot_item.setYRange(0.0, 360.0, padding=0.06)
        self._plot_item.setXRange(-self.window_s, 0.0, padding=0.01)

    def set_north(self, north: NorthReference) -> None:
        """Show headings against `north` from the next refresh on (readout, rose, plot)."""
        self.north = north
        label = north.label
        self._plot_item.setTitle(f"Heading ({label})", size="10pt")
        self._caption_text = CAPTION.replace("magnetic", label)
        self.caption.setText(self._caption_text)
        self.caption.setToolTip(f"{CAPTION_TIP}; {north.describe()}")

    def refresh(self, session: StreamSession | None, data_age_s: float = 0.0) -> None:
        """Redraw from the session's heading ring; `data_age_s`: how long ago the newest sample
        arrived, so the trace scrolls with the clock (and visibly stops when data stops)."""
        if session is None or session.config is None:
            return
        s = heading_series(session, self.window_s)
        n = s.count
        if n == 0:
            return
        t = s.t_s[-n:] - (data_age_s if math.isfinite(data_age_s) else 0.0)
        h = self.north.headings_deg(s.values[-n:, 0])
        breaks = ~s.connect[-n:]  # a wrap through 0/360, or a gap: no line to the next point
        if self.north.is_true:  # the declination moves the wraps through 0/360
            with np.errstate(invalid="ignore"):
                breaks[:-1] |= np.abs(np.diff(h)) > 180.0
        h_line = h.copy()
        h_line[:-1][breaks[:-1]] = np.nan
        t_draw, h_draw = peak_decimate(t, h_line, MAX_DISPLAY_POINTS)
        self.curve.setData(x=t_draw, y=h_draw, connect="finite")
        # samples that arrived without a valid heading: a grey line under the 0° grid line
        # (drawn only while the window holds one: most frames have none, and it costs)
        valid = np.isfinite(h)
        self.points_drawn = int(valid.sum())
        if self.points_drawn < n or self._rug_shown:
            rug = np.where(valid, np.nan, NO_HEADING_RUG_DEG)
            t_rug, rug_draw = peak_decimate(t, rug, MAX_DISPLAY_POINTS)
            self.no_heading_curve.setData(x=t_rug, y=rug_draw, connect="finite")
            self._rug_shown = self.points_drawn < n
        latest = float(h[-1])
        caption = CAPTION.replace("magnetic", self.north.label)
        stale = bool(self._stale_text)
        if math.isfinite(latest):
            self._set_readout(f"{latest:5.1f}° {compass_point(latest)}", caption)
            self.rose.show_heading(latest, stale=stale, north_label=self.north.label)
        else:
            self._set_readout("no heading", NO_HEADING)
            self.rose.show_heading(None, stale=stale, north_label=self.north.label)

    def _set_readout(self, text: str, caption: str) -> None:
        if text != self._readout_text:
            self._readout_text = text
            self.readout.setText(text)
        if caption != self._caption_text:
            self._caption_text = caption
            self.caption.setText(caption)

    def clear(self) -> None:
        self.curve.setData(x=[], y=[])
        self.no_heading_curve.setData(x=[], y=[])
        self._rug_shown = False
        self.points_drawn = 0
        self._set_readout("---.-°", CAPTION.replace("magnetic", self.north.label))
        self.rose.show_heading(None, stale=False, north_label=self.north.label)
