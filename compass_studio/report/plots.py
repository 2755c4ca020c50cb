"""The report's plots as reportlab vector drawings: a scatter of field projections (raw and
calibrated ellipsoid views) and time plots (|B| and dip with the flagged segments shaded).
Pure (reportlab.graphics only, no Qt), any thread. Points beyond `MAX_POINTS` are thinned
evenly: a plot, not the data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from reportlab.graphics.shapes import Circle, Drawing, Line, PolyLine, Rect, String
from reportlab.lib import colors

FloatArray = npt.NDArray[np.float64]

__all__ = ["projection_plot", "time_plot"]

MAX_POINTS = 1500
RAW_COLOUR = colors.HexColor("#1f77b4")
CALIBRATED_COLOUR = colors.HexColor("#2ca02c")
FLAG_COLOUR = colors.HexColor("#f4c7c3")
AXIS_COLOUR = colors.HexColor("#444444")
GRID_COLOUR = colors.HexColor("#dddddd")
FONT = "Helvetica"


def _nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / count
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _label(value: float) -> str:
    return f"{value:g}" if abs(value) < 1e4 else f"{value:.3g}"


class _Frame:
    """A plot area inside a drawing, with data -> drawing coordinates."""

    def __init__(
        self,
        d: Drawing,
        box: tuple[float, float, float, float],
        xr: tuple[float, float],
        yr: tuple[float, float],
    ) -> None:
        self.d, (self.x0, self.y0, self.w, self.h) = d, box
        self.xr, self.yr = xr, yr

    def x(self, v: float) -> float:
        lo, hi = self.xr
        return self.x0 + (v - lo) / (hi - lo) * self.w

    def y(self, v: float) -> float:
        lo, hi = self.yr
        return self.y0 + (v - lo) / (hi - lo) * self.h

    def axes(self, xlabel: str, ylabel: str) -> None:
        d = self.d
        for tx in _nice_ticks(*self.xr):
            d.add(
                Line(
                    self.x(tx),
                    self.y0,
                    self.x(tx),
                    self.y0 + self.h,
                    strokeColor=GRID_COLOUR,
                    strokeWidth=0.3,
                )
            )
            d.add(
                String(
                    self.x(tx),
                    self.y0 - 9,
                    _label(tx),
                    fontName=FONT,
                    fontSize=6,
                    textAnchor="middle",
                )
            )
        for ty in _nice_ticks(*self.yr):
            d.add(
                Line(
                    self.x0,
                    self.y(ty),
                    self.x0 + self.w,
                    self.y(ty),
                    strokeColor=GRID_COLOUR,
                    strokeWidth=0.3,
                )
            )
            d.add(
                String(
                    self.x0 - 3,
                    self.y(ty) - 2,
                    _label(ty),
                    fontName=FONT,
                    fontSize=6,
                    textAnchor="end",
                )
            )
        d.add(
            Rect(
                self.x0,
                self.y0,
                self.w,
                self.h,
                fillColor=None,
                strokeColor=AXIS_COLOUR,
                strokeWidth=0.6,
            )
        )
        d.add(
            String(
                self.x0 + self.w / 2,
                self.y0 - 19,
                xlabel,
                fontName=FONT,
                fontSize=7,
                textAnchor="middle",
            )
        )
        d.add(String(self.x0, self.y0 + self.h + 4, ylabel, fontName=FONT, fontSize=7))


def _thin(n: int, limit: int = MAX_POINTS) -> slice:
    return slice(None, None, max(1, math.ceil(n / limit)))


def _span(*arrays: FloatArray, pad: float = 0.06) -> tuple[float, float]:
    values = np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.zeros(0)
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    extra = (hi - lo) * pad
    return lo - extra, hi + extra


def projection_plot(
    sets: Sequence[tuple[FloatArray, colors.Color]],
    axes: tuple[int, int],
    title: str,
    size: float = 150.0,
) -> Drawing:
    """Field samples (M x 3 uT) projected on two axes (0 x, 1 y, 2 z), one colour per set, on
    equal scales (a sphere looks round), each axis centred on its own samples (a raw field
    sits around the hard iron, far from 0)."""
    names = "xyz"
    d = Drawing(size, size + 14)
    a, b = axes
    xr = _span(*[s[0][:, a] for s in sets])
    yr = _span(*[s[0][:, b] for s in sets])
    half = max(xr[1] - xr[0], yr[1] - yr[0]) / 2
    xc, yc = (xr[0] + xr[1]) / 2, (yr[0] + yr[1]) / 2
    frame = _Frame(
        d, (30, 24, size - 36, size - 36), (xc - half, xc + half), (yc - half, yc + half)
    )
    frame.axes(f"{names[a]} (uT)", f"{names[b]} (uT)")
    for points, colour in sets:
        for p in points[_thin(len(points))]:
            d.add(Circle(frame.x(p[a]), frame.y(p[b]), 0.8, fillColor=colour, strokeColor=None))
    d.add(
        String(
            size / 2, size + 4, title, fontName="Helvetica-Bold", fontSize=8, textAnchor="middle"
        )
    )
    return d


def time_plot(
    t_s: FloatArray,
    values: FloatArray,
    *,
    ylabel: str,
    flagged: Sequence[tuple[float, float]] = (),
    reference: float | None = None,
    band: float | None = None,
    beside: float | None = None,
    width: float = 480.0,
    height: float = 130.0,
) -> Drawing:
    """`values` over `t_s` (NaN: a gap in the line), flagged spans shaded, the reference as a
    dark line with its tolerance band dashed, and a value shown beside (the model's) dotted."""
    d = Drawing(width, height)
    finite = np.isfinite(values)
    extra = [np.array([reference - (band or 0), reference + (band or 0)])] if reference else []
    lo, hi = _span(values, *extra)
    t_lo, t_hi = (float(t_s[0]), float(t_s[-1])) if len(t_s) > 1 else (0.0, 1.0)
    frame = _Frame(d, (40, 26, width - 50, height - 40), (t_lo, max(t_hi, t_lo + 1e-6)), (lo, hi))
    for start, end in flagged:
        x0, x1 = frame.x(max(start, t_lo)), frame.x(min(end, t_hi))
        d.add(
            Rect(x0, frame.y0, max(0.8, x1 - x0), frame.h, fillColor=FLAG_COLOUR, strokeColor=None)
        )
    frame.axes("t_s (s)", ylabel)
    keep = _thin(len(t_s), 3000)
    t, v, ok = t_s[keep], values[keep], finite[keep]
    run: list[float] = []
    for ti, vi, good in zip(t, v, ok, strict=True):
        if good and lo <= vi <= hi:
            run += [frame.x(float(ti)), frame.y(float(vi))]
        elif run:
            d.add(PolyLine(run, strokeColor=RAW_COLOUR, strokeWidth=0.6))
            run = []
    if len(run) >= 4:
        d.add(PolyLine(run, strokeColor=RAW_COLOUR, strokeWidth=0.6))

    def level(y: float, colour: colors.Color, width_pt: float, dash: list[int] | None) -> None:
        """A horizontal line across the frame at `y`, where the frame shows it."""
        if lo <= y <= hi:
            line = Line(frame.x0, frame.y(y), frame.x0 + frame.w, frame.y(y))
            line.strokeColor, line.strokeWidth, line.strokeDashArray = colour, width_pt, dash
            d.add(line)

    if reference is not None:
        level(reference, AXIS_COLOUR, 0.8, None)
        if band:
            for sign in (-1, 1):
                level(reference + sign * band, AXIS_COLOUR, 0.5, [3, 2])
    if beside is not None:
        level(beside, CALIBRATED_COLOUR, 0.6, [1, 2])
    return d
