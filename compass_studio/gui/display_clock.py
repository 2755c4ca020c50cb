"""The display clock: drives the views' redraws at most `fps` times a second, and measures it.

Owns `DisplayClock`. GUI thread. A tick runs the window's `on_tick` (views pull data and call
`setData`); a zero-delay timer queued after it fires once Qt has delivered what the tick caused
(paints, posted events), which ends the frame. The next tick is scheduled only then, at least
`MIN_IDLE_S` later: a frame that overruns its period delays the next one, so ticks never run back
to back and BLE notifications, GATT answers and the calibrator's results always get the loop
between two frames; the schedule itself is kept (overruns are made up by shorter gaps, so an
occasional long frame costs no tick; only a backlog of more than `MAX_BACKLOG_PERIODS`, a
display that cannot keep up, drops ticks). Frame times (tick + the paints it caused) are kept
for the soak.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable

from PySide6.QtCore import QObject, Qt, QTimer

#: idle time left to the loop between two frames, however long a frame took (s)
MIN_IDLE_S = 0.008
#: periods the schedule may fall behind and still make them up with shorter gaps
MAX_BACKLOG_PERIODS = 4
#: frame times kept (the last minute at 30 frames/s)
FRAME_HISTORY = 1800


def next_tick(due_s: float, now_s: float, period_s: float) -> tuple[float, float]:
    """(when the next tick is due, how long to wait for it) after a frame that ended at `now_s`,
    the last tick having been due at `due_s`. Ticks keep to a fixed schedule: after a frame that
    overran, the next ones come sooner (always MIN_IDLE_S after the last frame, never back to
    back) until the schedule is kept again; more than MAX_BACKLOG_PERIODS behind, ticks are
    dropped and the schedule starts again from now."""
    due_s += period_s
    if now_s + MIN_IDLE_S > due_s + MAX_BACKLOG_PERIODS * period_s:
        due_s = now_s + MIN_IDLE_S
    return due_s, max(due_s - now_s, MIN_IDLE_S)


class DisplayClock(QObject):
    def __init__(self, fps: float, on_tick: Callable[[], None], parent: QObject) -> None:
        super().__init__(parent)
        self.period_s = 1.0 / fps
        self._on_tick = on_tick
        self._tick_timer = QTimer(self)
        self._tick_timer.setSingleShot(True)
        self._tick_timer.setTimerType(Qt.TimerType.PreciseTimer)
        self._tick_timer.timeout.connect(self._tick)
        self._frame_end = QTimer(self)
        self._frame_end.setSingleShot(True)
        self._frame_end.setInterval(0)
        self._frame_end.timeout.connect(self._frame_done)
        self._tick_start_s = 0.0
        self._due_s = 0.0  # perf_counter time the next tick is due (0: not started)
        self._running = False
        self.ticks = 0
        #: seconds from each tick's start to the end of what it caused (paints included)
        self.frame_s: collections.deque[float] = collections.deque(maxlen=FRAME_HISTORY)
        #: called at the end of every frame (the soak counts painted frames there)
        self.frame_listeners: list[Callable[[], None]] = []

    @property
    def running(self) -> bool:
        return self._running

    def start(self) -> None:
        if not self._running:
            self._running = True
            if not self._frame_end.isActive():
                self._tick_timer.start(0)

    def stop(self) -> None:
        self._running = False
        self._due_s = 0.0
        self._tick_timer.stop()

    def _tick(self) -> None:
        self._tick_start_s = time.perf_counter()
        if self._due_s == 0.0:
            self._due_s = self._tick_start_s
        self.ticks += 1
        try:
            self._on_tick()
        finally:
            self._frame_end.start()

    def _frame_done(self) -> None:
        frame_s = time.perf_counter() - self._tick_start_s
        self.frame_s.append(frame_s)
        for listener in self.frame_listeners:
            listener()
        if self._running:
            self._due_s, wait_s = next_tick(self._due_s, time.perf_counter(), self.period_s)
            self._tick_timer.start(round(wait_s * 1000))
