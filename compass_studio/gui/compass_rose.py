"""The compass rose: a dial with the heading as a pointer and in large numerals, readable from a
metre away.

Owns `CompassRose`. GUI thread. `show_heading()` is called from the display clock's tick (via
the heading view) and asks for a repaint only when what is drawn changes (the heading rounded to
0.1°, stale or not, which north); Qt paints nothing while the widget is hidden. Pens, brushes and
fonts are made once and shared by every paint, and what does not move (the face and ring
under the pointer; the scale and the hub over it: most of a paint's cost, antialiased) is
drawn once per size into two pixmaps that every paint copies.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import (
    QBrush,
    QColor,
    QFont,
    QPainter,
    QPaintEvent,
    QPen,
    QPixmap,
    QPolygonF,
)
from PySide6.QtWidgets import QSizePolicy, QWidget

#: the dial's smallest side (px) and the heading numerals' size (pt): readable from a metre
MIN_DIAL_PX = 210
NUMERAL_PT = 24
CARDINAL_PT = 13
SCALE_PT = 8
CARDINALS = ((0, "N"), (90, "E"), (180, "S"), (270, "W"))
#: the hub under the numerals, a share of the dial's radius (it covers the pointer's base)
HUB_RADIUS = 0.48

_INK = QColor("#24292f")
_MUTED = QColor("#8c959f")
_NORTH = QColor("#cf222e")
_POINTER = QColor("#54aeff")


@contextlib.contextmanager
def _antialiased(pixmap: QPixmap) -> Iterator[QPainter]:
    painter = QPainter(pixmap)
    painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
    try:
        yield painter
    finally:
        painter.end()


class CompassRose(QWidget):
    """A fixed card (north up) with a pointer at the heading and the heading in its centre."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setMinimumSize(MIN_DIAL_PX, MIN_DIAL_PX)
        policy = QSizePolicy(QSizePolicy.Policy.Preferred, QSizePolicy.Policy.Preferred)
        policy.setHeightForWidth(True)
        self.setSizePolicy(policy)
        # opaque: a repaint fills its own background, so Qt does not repaint every parent
        # under the dial first (the window, the splitter, the heading view) at 30 frames/s
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent, True)
        self.heading_deg: float | None = None
        self.stale = False
        self.north_label = "magnetic"
        self.paints = 0
        self._numeral_font = QFont()
        self._numeral_font.setPointSize(NUMERAL_PT)
        self._numeral_font.setBold(True)
        self._cardinal_font = QFont()
        self._cardinal_font.setPointSize(CARDINAL_PT)
        self._cardinal_font.setBold(True)
        self._scale_font = QFont()
        self._scale_font.setPointSize(SCALE_PT)
        self._ring_pen = QPen(_INK, 2.0)
        self._tick_pen = QPen(_INK, 1.0)
        self._face_brush = QBrush(QColor("#ffffff"))
        self._hub_pen = QPen(QColor("#d0d7de"), 1.0)
        self._pointer_brush = QBrush(_POINTER)
        self._stale_brush = QBrush(_MUTED)
        self._no_pen = QPen(Qt.PenStyle.NoPen)
        # (under the pointer, over it), drawn for `_layers_key`
        self._layers: tuple[QPixmap, QPixmap] | None = None
        self._layers_key: tuple[int, int, float] = (0, 0, 0.0)

    def heightForWidth(self, width: int) -> int:
        return width

    def show_heading(self, heading_deg: float | None, *, stale: bool, north_label: str) -> None:
        """What the dial shows; repaints only when that changed."""
        value = None if heading_deg is None or not math.isfinite(heading_deg) else heading_deg
        shown = None if value is None else round(value % 360.0, 1)
        if (shown, stale, north_label) == (self.heading_deg, self.stale, self.north_label):
            return
        self.heading_deg, self.stale, self.north_label = shown, stale, north_label
        self.update()

    def numeral_text(self) -> str:
        return (
            "---°" if self.heading_deg is None else f"{self.heading_deg:.0f}°".replace("360°", "0°")
        )

    # ------------------------------------------------------------------ painting

    def paintEvent(self, _event: QPaintEvent) -> None:
        self.paints += 1
        side = min(self.width(), self.height())
        radius = side / 2.0 - 4.0
        centre = QPointF(self.width() / 2.0, self.height() / 2.0)
        under, over = self._static_layers(centre, radius)
        painter = QPainter(self)
        painter.drawPixmap(0, 0, under)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        # the pointer under the scale: the letter it points at stays readable
        self._paint_pointer(painter, centre, radius)
        painter.drawPixmap(0, 0, over)
        self._paint_numerals(painter, centre, radius)
        painter.end()

    def _static_layers(self, centre: QPointF, radius: float) -> tuple[QPixmap, QPixmap]:
        """(the background, face and ring; the scale and the hub on transparency), pixmaps the
        widget's size, drawn again only on resize or on a screen of another pixel ratio."""
        ratio = self.devicePixelRatioF()
        key = (self.width(), self.height(), ratio)
        if self._layers is None or key != self._layers_key:
            under, over = (self._pixmap(ratio) for _ in range(2))
            under.fill(self.palette().window().color())  # opaque: see __init__
            with _antialiased(under) as painter:
                painter.setPen(self._ring_pen)
                painter.setBrush(self._face_brush)
                painter.drawEllipse(centre, radius, radius)
            over.fill(Qt.GlobalColor.transparent)
            with _antialiased(over) as painter:
                self._paint_scale(painter, centre, radius)
                hub = radius * HUB_RADIUS
                painter.setPen(self._hub_pen)
                painter.setBrush(self._face_brush)
                painter.drawEllipse(centre, hub, hub)
            self._layers, self._layers_key = (under, over), key
        return self._layers

    def _pixmap(self, ratio: float) -> QPixmap:
        pixmap = QPixmap(round(self.width() * ratio), round(self.height() * ratio))
        pixmap.setDevicePixelRatio(ratio)
        return pixmap

    def _paint_scale(self, painter: QPainter, centre: QPointF, radius: float) -> None:
        painter.setPen(self._tick_pen)
        for deg in range(0, 360, 10):
            inner = radius * (0.86 if deg % 30 == 0 else 0.91)
            a = math.radians(deg)
            dx, dy = math.sin(a), -math.cos(a)
            painter.drawLine(
                QPointF(centre.x() + dx * inner, centre.y() + dy * inner),
                QPointF(centre.x() + dx * radius, centre.y() + dy * radius),
            )
        painter.setFont(self._scale_font)
        for deg in range(30, 360, 30):
            if deg % 90:
                self._text_at(painter, centre, radius * 0.74, deg, str(deg), 28.0)
        painter.setFont(self._cardinal_font)
        for deg, name in CARDINALS:
            painter.setPen(QPen(_NORTH if deg == 0 else _INK))
            self._text_at(painter, centre, radius * 0.72, deg, name, 30.0)

    @staticmethod
    def _text_at(
        painter: QPainter, centre: QPointF, r: float, deg: float, text: str, box_px: float
    ) -> None:
        a = math.radians(deg)
        x, y = centre.x() + math.sin(a) * r, centre.y() - math.cos(a) * r
        rect = QRectF(x - box_px, y - box_px / 2.0, 2.0 * box_px, box_px)
        painter.drawText(rect, Qt.AlignmentFlag.AlignCenter, text)

    def _paint_pointer(self, painter: QPainter, centre: QPointF, radius: float) -> None:
        if self.heading_deg is None:
            return
        a = math.radians(self.heading_deg)
        dx, dy = math.sin(a), -math.cos(a)
        px, py = -dy, dx  # perpendicular
        tip = QPointF(centre.x() + dx * radius * 0.97, centre.y() + dy * radius * 0.97)
        base_r, half_w = radius * 0.50, radius * 0.09
        base = QPointF(centre.x() + dx * base_r, centre.y() + dy * base_r)
        wedge = QPolygonF(
            [
                tip,
                QPointF(base.x() + px * half_w, base.y() + py * half_w),
                QPointF(base.x() - px * half_w, base.y() - py * half_w),
            ]
        )
        painter.setPen(self._no_pen)
        painter.setBrush(self._stale_brush if self.stale else self._pointer_brush)
        painter.drawPolygon(wedge)

    def _paint_numerals(self, painter: QPainter, centre: QPointF, radius: float) -> None:
        hub = radius * HUB_RADIUS
        painter.setPen(QPen(_MUTED if self.stale else _INK))
        painter.setFont(self._numeral_font)
        rect = QRectF(centre.x() - hub, centre.y() - hub * 0.75, 2.0 * hub, hub * 1.1)
        painter.drawText(rect, Qt.AlignmentFlag.AlignCenter, self.numeral_text())
        painter.setFont(self._scale_font)
        painter.setPen(QPen(_MUTED))
        small = QRectF(centre.x() - hub, centre.y() + hub * 0.3, 2.0 * hub, hub * 0.45)
        painter.drawText(small, Qt.AlignmentFlag.AlignCenter, self.north_label)
