"""Colours, pens and pyqtgraph settings shared by every view. GUI thread only.

One light theme: white plot backgrounds, dark text, axis colours X red, Y green, Z blue (the
usual convention), verdict colours from green (good) to red (refused).
"""

from __future__ import annotations

import pyqtgraph as pg
from PySide6.QtGui import QPixmapCache
from PySide6.QtWidgets import QGraphicsItem

AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # X, Y, Z
AXIS_NAMES = ("X", "Y", "Z")
HEADING_COLOUR = "#222222"
RAW_COLOUR = "#1f77b4"
CALIBRATED_COLOUR = "#2ca02c"
REFERENCE_COLOUR = "#7f7f7f"
FLAG_COLOUR = (214, 39, 40, 60)
VERDICT_COLOURS = {
    "good": "#1a7f37",
    "acceptable": "#9a6700",
    "poor": "#bc4c00",
    "refused": "#cf222e",
    "none": "#57606a",
}
#: coverage region colours by sample count: 0, 1, 2, 3 or more
COVERAGE_COLOURS = ("#cf222e", "#fb8f44", "#d4a72c", "#2da44e")
DISPLAY_FPS = 30.0
#: Qt's pixmap cache (KB): room for every plot's cached axes at 4K
PIXMAP_CACHE_KB = 96 * 1024

_applied = False


def apply() -> None:
    """Set pyqtgraph's global options (once, before the first plot is made)."""
    global _applied
    if _applied:
        return
    pg.setConfigOptions(background="w", foreground="#24292f", antialias=False)
    # the plots' cached axes (style_plot) live in Qt's pixmap cache: each is about the size of
    # its plot, and a dozen plots overflow the default 10 MB, which would re-render them all
    QPixmapCache.setCacheLimit(max(QPixmapCache.cacheLimit(), PIXMAP_CACHE_KB))
    _applied = True


def pen(colour: str, width: float = 1.0) -> pg.QtGui.QPen:
    """A pen; keep the width at 1 (cosmetic) on live curves: Qt draws wider lines far slower."""
    return pg.mkPen(colour, width=width)


def style_plot(
    plot: pg.PlotItem, left: str, left_units: str, bottom: str, bottom_units: str
) -> None:
    """Axis labels with units, a light grid; SI prefixes off (units are already scaled)."""
    for name, text, units in (("left", left, left_units), ("bottom", bottom, bottom_units)):
        axis = plot.getAxis(name)
        axis.enableAutoSIPrefix(False)
        plot.setLabel(name, text, units=units)
    plot.showGrid(x=True, y=True, alpha=0.25)
    plot.setMenuEnabled(False)
    # With the grid on, an axis item spans the whole plot, so every curve update repainted
    # its ticks, grid lines and labels; cached, a repaint is a pixmap copy until the axis
    # itself changes (range, size, labels).
    for name in ("left", "bottom"):
        plot.getAxis(name).setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
