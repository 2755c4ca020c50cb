"""The cheap paint paths draw what the expensive ones did: the ellipsoid view's point clouds, the
compass rose's cached scale, the plots' cached axes; and an empty plot says why (real widgets,
rendered offscreen)."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtGui import QColor, QImage
from PySide6.QtWidgets import QApplication, QGraphicsItem

from compass_studio.gui import theme
from compass_studio.gui.compass_rose import CompassRose
from compass_studio.gui.point_cloud import PointCloudItem


def _app() -> QApplication:
    app = QApplication.instance() or QApplication(["compass-studio-tests"])
    assert isinstance(app, QApplication)
    return app


def _coloured_pixels(image: QImage, colour: str) -> int:
    target = QColor(colour).rgb()
    return sum(
        1
        for y in range(image.height())
        for x in range(image.width())
        if image.pixel(x, y) == target
    )


def test_point_cloud_draws_its_finite_points_and_bounds_them() -> None:
    _app()
    theme.apply()
    widget = pg.PlotWidget()
    widget.resize(300, 300)
    cloud = PointCloudItem("#1f77b4", size_px=3.0)
    widget.addItem(cloud)
    cloud.setData([0.0, 10.0, np.nan, 5.0], [0.0, 10.0, 3.0, np.inf])
    assert cloud.count == 2  # the NaN and the inf are left out
    assert cloud.dataBounds(0) == (0.0, 10.0) and cloud.dataBounds(1) == (0.0, 10.0)
    widget.setRange(xRange=(-5, 15), yRange=(-5, 15), padding=0)
    widget.show()
    _app().processEvents()
    drawn = _coloured_pixels(widget.grab().toImage(), "#1f77b4")
    assert 2 * 4 <= drawn <= 2 * 16  # two dots of about 3x3 pixels
    cloud.setData([], [])
    assert cloud.count == 0 and cloud.dataBounds(0) == (None, None)
    _app().processEvents()
    assert _coloured_pixels(widget.grab().toImage(), "#1f77b4") == 0


def test_rose_face_and_scale_are_cached_per_size_and_the_pointer_moves_over_them() -> None:
    _app()
    rose = CompassRose()
    rose.resize(220, 220)
    rose.show_heading(90.0, stale=False, north_label="magnetic")
    east = rose.grab().toImage()
    cached = rose._layers
    rose.show_heading(270.0, stale=False, north_label="magnetic")
    west = rose.grab().toImage()
    assert rose._layers is cached  # a new heading does not redraw the face, scale or hub
    assert east != west
    # the pointer's colour sits on the right of the dial at 90 deg, on the left at 270
    pointer = "#54aeff"
    right_half = east.copy(110, 0, 110, 220)
    left_half = east.copy(0, 0, 110, 220)
    assert _coloured_pixels(right_half, pointer) > 50 and _coloured_pixels(left_half, pointer) == 0
    assert _coloured_pixels(west.copy(0, 0, 110, 220), pointer) > 50
    rose.resize(260, 260)
    rose.grab()
    assert rose._layers is not cached  # a new size draws the layers again


def test_styled_plots_cache_their_axes() -> None:
    _app()
    widget = pg.PlotWidget()  # kept: the plot item dies with its widget
    plot = widget.getPlotItem()
    theme.style_plot(plot, "heading", "°", "time", "s")
    for name in ("left", "bottom"):
        assert plot.getAxis(name).cacheMode() is QGraphicsItem.CacheMode.DeviceCoordinateCache


def test_interference_panel_says_why_the_dip_plot_is_empty_while_the_unit_moves() -> None:
    from compass_studio.calibration import inspect_interference
    from compass_studio.gui.interference_panel import DIP_TITLE, DIP_TITLE_MOVING, InterferencePanel

    _app()
    panel = InterferencePanel()
    t = np.arange(200) / 50.0
    mag = np.tile([20.0, 0.0, 48.0], (200, 1))  # 52 uT, dip about 67 deg
    still = np.tile([0.0, 0.0, -9.80665], (200, 1))
    panel.refresh(inspect_interference(t, mag, still))
    assert panel.dip_title == DIP_TITLE
    shaken = still + np.column_stack((6.0 * np.sin(7.0 * t), np.zeros(200), np.zeros(200)))
    panel.refresh(inspect_interference(t, mag, shaken))
    assert panel.dip_title == DIP_TITLE_MOVING
    panel.clear()
    assert panel.dip_title == DIP_TITLE
