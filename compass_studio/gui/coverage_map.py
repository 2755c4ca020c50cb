"""The coverage map: which of the 100 equal-area regions of field directions (in the unit's
frame) hold samples, drawn as two hemispheres, with the engine's hint on where to turn.

Owns `CoverageMap` and `hemisphere_xy()` (Lambert azimuthal equal-area projection; pure).
GUI thread; `refresh(snapshot)` runs on the display timer and redraws only when a new refit
arrived. Colours: red empty, orange 1 sample, yellow 2, green 3 or more (MotionCal's costs).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pyqtgraph as pg
from PySide6.QtGui import QBrush
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from compass_studio.calibration import REGION_CENTRES, REGION_COUNT, CoverageReport, LiveSnapshot
from compass_studio.gui import theme

FloatArray = npt.NDArray[np.float64]
_RIM = np.sqrt(2.0)


def hemisphere_xy(directions: FloatArray, upper: bool) -> FloatArray:
    """Project unit vectors onto a disc of radius sqrt(2) (equal-area, centred on +Z or -Z).

    Upper hemisphere seen from +Z (X right, Y up); lower seen from -Z (X right, Y down)."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    z = d[:, 2] if upper else -d[:, 2]
    k = np.sqrt(2.0 / np.maximum(1.0 + z, 1e-9))
    y = d[:, 1] if upper else -d[:, 1]
    return np.column_stack([k * d[:, 0], k * y])


def count_colours(counts: npt.ArrayLike) -> list[str]:
    c = np.minimum(np.asarray(counts, dtype=np.int64), 3)
    return [theme.COVERAGE_COLOURS[int(v)] for v in c]


class CoverageMap(QWidget):
    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.graphics = pg.GraphicsLayoutWidget()
        self.graphics.setFixedHeight(230)
        self._upper_idx = np.flatnonzero(REGION_CENTRES[:, 2] >= 0.0)
        self._lower_idx = np.flatnonzero(REGION_CENTRES[:, 2] < 0.0)
        self.counts: tuple[int, ...] = (0,) * REGION_COUNT
        self._sequence = -1
        self._spots: list[pg.ScatterPlotItem] = []
        # one shared brush per colour: per-point brush objects defeat pyqtgraph's symbol cache
        self._brushes = {c: pg.mkBrush(c) for c in theme.COVERAGE_COLOURS}
        self._shown_classes: tuple[int, ...] | None = None
        for col, (upper, idx) in enumerate(((True, self._upper_idx), (False, self._lower_idx))):
            plot = self.graphics.addPlot(
                row=0,
                col=col,
                title="+Z half, from above" if upper else "−Z half, from below",
            )
            plot.setAspectLocked(True)
            plot.hideAxis("left")
            plot.hideAxis("bottom")
            plot.setMouseEnabled(x=False, y=False)
            plot.hideButtons()
            plot.setMenuEnabled(False)
            plot.setRange(xRange=(-1.75, 1.75), yRange=(-1.75, 1.75), padding=0.0)
            t = np.linspace(0.0, 2.0 * np.pi, 121)
            plot.plot(_RIM * np.cos(t), _RIM * np.sin(t), pen=pg.mkPen("#8c959f", width=1))
            ends = (
                ("+X", 1.58, 0.0),
                ("−X", -1.58, 0.0),
                ("+Y" if upper else "−Y", 0.0, 1.58),
                ("−Y" if upper else "+Y", 0.0, -1.58),
                ("+Z" if upper else "−Z", 0.0, 0.0),
            )
            for text, x, y in ends:
                label = pg.TextItem(text, color="#24292f", anchor=(0.5, 0.5))
                label.setPos(x, y)
                plot.addItem(label)
            xy = hemisphere_xy(REGION_CENTRES[idx], upper)
            spots = pg.ScatterPlotItem(
                x=xy[:, 0],
                y=xy[:, 1],
                size=15,
                pen=pg.mkPen("#ffffff", width=1),
                brush=self._brushes_for(np.zeros(len(idx))),
            )
            plot.addItem(spots)
            self._spots.append(spots)
        legend = " ".join(
            f"<span style='color:{c}'>&#9679;</span> {t}"
            for c, t in zip(theme.COVERAGE_COLOURS, ("empty", "1", "2", "3+ samples"), strict=True)
        )
        self.legend = QLabel(legend)
        self.summary = QLabel("0 of 100 regions covered")
        self.summary.setStyleSheet("font-weight: 600;")
        self.summary.setWordWrap(True)
        self.hint = QLabel("Stream with raw axes and turn the unit through every orientation.")
        self.hint.setWordWrap(True)
        self.hint.setStyleSheet("color: #0969da; font-weight: 600;")
        caption = QLabel("Dots: 100 equal-area regions of the field direction in the unit's frame.")
        caption.setWordWrap(True)
        caption.setStyleSheet("color: #57606a;")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.graphics, 1)
        layout.addWidget(self.legend)
        layout.addWidget(self.summary)
        layout.addWidget(self.hint)
        layout.addWidget(caption)

    def _brushes_for(self, counts: npt.ArrayLike) -> list[QBrush]:
        return [self._brushes[c] for c in count_colours(counts)]

    def refresh(self, snapshot: LiveSnapshot | None) -> None:
        sequence = snapshot.sequence if snapshot else 0
        if sequence == self._sequence:
            return
        self._sequence = sequence
        cov = snapshot.report.coverage if snapshot else None
        self.show_coverage(cov)

    def show_coverage(self, cov: CoverageReport | None) -> None:
        counts = np.array(cov.region_counts if cov else (0,) * REGION_COUNT)
        self.counts = tuple(int(c) for c in counts)
        classes = tuple(int(c) for c in np.minimum(counts, 3))
        if classes != self._shown_classes:  # the dots change colour only now and then
            self._shown_classes = classes
            for spots, idx in zip(self._spots, (self._upper_idx, self._lower_idx), strict=True):
                spots.setBrush(self._brushes_for(counts[idx]))
        covered = int(np.count_nonzero(counts))
        if cov is None:
            self.summary.setText(f"{covered} of {REGION_COUNT} regions covered")
            self.hint.setText("Stream with raw axes and turn the unit through every orientation.")
            return
        self.summary.setText(
            f"{covered} of {REGION_COUNT} regions covered, gaps {cov.gaps_pct:.1f} %"
        )
        self.hint.setText(
            f"Next: {cov.hint}." if cov.hint else "Every region has samples: coverage complete."
        )

    def clear(self) -> None:
        self._sequence = -1
        self.show_coverage(None)
