"""Axis ranges set by hand, only when the data leaves them: pyqtgraph's auto-range recomputes
bounds and relays out the axes on every update, which costs a visible share of a frame.

Owns `RangeKeeper` (pure logic plus the setter it is given). GUI thread.
"""

from __future__ import annotations

import math
from collections.abc import Callable

#: room added on each side when the range is set (fraction of the data's span)
MARGIN = 0.15
#: the range shrinks when the data spans less than this fraction of it
SHRINK_BELOW = 0.35


class RangeKeeper:
    def __init__(self, set_range: Callable[[float, float], None], min_span: float) -> None:
        self._set_range = set_range
        self.min_span = min_span
        self.range: tuple[float, float] | None = None
        self.changes = 0

    def update(self, lo: float, hi: float) -> None:
        """The data now spans [lo, hi]; change the axis only if it no longer fits well."""
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return
        current = self.range
        if current is not None:
            inside = current[0] <= lo and hi <= current[1]
            span = current[1] - current[0]
            if (inside and (hi - lo) >= SHRINK_BELOW * span) or (span <= self.min_span and inside):
                return
        pad = max(hi - lo, self.min_span) * MARGIN
        centre_lo, centre_hi = lo, hi
        if hi - lo < self.min_span:
            mid = (lo + hi) / 2.0
            centre_lo, centre_hi = mid - self.min_span / 2.0, mid + self.min_span / 2.0
        self.range = (centre_lo - pad, centre_hi + pad)
        self.changes += 1
        self._set_range(*self.range)

    def reset(self) -> None:
        self.range = None
