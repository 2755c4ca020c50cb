"""A cloud of equal dots in a plot, drawn in one `QPainter.drawPoints` call.

Owns `PointCloudItem`. GUI thread. pyqtgraph's `ScatterPlotItem` keeps a record per point
(symbol, size, pen, brush, atlas rectangle) and rebuilds it on every `setData`: for hundreds of
identical dots redrawn twice a second that was a tenth of the studio's CPU. Here a redraw is
one copy of the coordinates into a `QPolygonF` and one C++ call; the dot is a cosmetic square
pen, so it keeps its pixel size at any zoom.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pyqtgraph as pg
from PySide6.QtCore import QRectF, Qt
from PySide6.QtGui import QColor, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import QStyleOptionGraphicsItem, QWidget


class PointCloudItem(pg.GraphicsObject):
    """Dots of `size_px` in `colour` at (x, y) in data coordinates."""

    def __init__(self, colour: str, size_px: float = 3.0) -> None:
        super().__init__()
        self._pen = QPen(QColor(colour), size_px)
        self._pen.setCosmetic(True)  # pixels, not data units
        self._pen.setCapStyle(Qt.PenCapStyle.SquareCap)  # a third of a round dot's cost
        self._points = QPolygonF()
        self._bounds = QRectF()
        self.count = 0

    def setData(self, x: npt.ArrayLike, y: npt.ArrayLike) -> None:
        x_arr, y_arr = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        keep = np.isfinite(x_arr) & np.isfinite(y_arr)
        x_arr, y_arr = x_arr[keep], y_arr[keep]
        self.prepareGeometryChange()
        self.count = int(x_arr.size)
        self._points = pg.functions.create_qpolygonf(self.count)
        if self.count:
            coords = pg.functions.ndarray_from_qpolygonf(self._points)
            coords[:, 0], coords[:, 1] = x_arr, y_arr
            x_lo, x_hi, y_lo, y_hi = x_arr.min(), x_arr.max(), y_arr.min(), y_arr.max()
            self._bounds = QRectF(float(x_lo), float(y_lo), float(x_hi - x_lo), float(y_hi - y_lo))
        else:
            self._bounds = QRectF()
        self.informViewBoundsChanged()
        self.update()

    def dataBounds(
        self, ax: int, frac: float = 1.0, orthoRange: object = None
    ) -> tuple[float, float] | tuple[None, None]:
        if not self.count:
            return (None, None)
        r = self._bounds
        return (r.left(), r.right()) if ax == 0 else (r.top(), r.bottom())

    def boundingRect(self) -> QRectF:
        if not self.count:
            return QRectF()
        # the dots reach half their width beyond the outermost centres: that much in pixels
        px_w, px_h = self.pixelWidth() or 0.0, self.pixelHeight() or 0.0
        half_w, half_h = px_w * self._pen.widthF(), px_h * self._pen.widthF()
        return self._bounds.adjusted(-half_w, -half_h, half_w, half_h)

    def paint(
        self, painter: QPainter, _option: QStyleOptionGraphicsItem, _widget: QWidget | None = None
    ) -> None:
        if self.count:
            painter.setPen(self._pen)
            painter.drawPoints(self._points)
