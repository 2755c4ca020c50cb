"""`compass-studio --soak S`: the studio's own liveness measurement, on the real window.

Owns `SoakOptions` and `run_soak(window, options) -> dict`. GUI thread (the qasync loop). The
soak connects to the first unit, streams with the live calibration running, shows every tab for
an equal share of S seconds (S counts from the first streamed sample), lets the controller read
the unit's status once a second, and returns the figures the README defines:
fps (display ticks that painted the always-visible heading readout or plot, per second),
frame_ms_p50/p99 (a tick and the paints it caused), loop_lag_ms_p99 (a 10 ms sleeper's lateness),
cpu_pct (this process, utime + stime over the S seconds, % of one core, children excluded),
received/lost (summed over every stream), latency_ms_p99, gatt_read_ms_p50/max, min_window_px,
gc_ms_max (the longest pause of Python's garbage collector on this thread),
reconnects, link_lost_notices and, with `write`, writeback_ms.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from PySide6.QtCore import QEvent, QObject

from compass_studio.device.session import StreamSession

if TYPE_CHECKING:
    from compass_studio.gui.main_window import MainWindow

#: how long the soak waits for the first streamed sample before it says no unit streamed (s)
FIRST_SAMPLE_TIMEOUT_S = 30.0
LOOP_PROBE_S = 0.010
#: how often the soak samples the window's minimum size and polls the write-back (s)
POLL_S = 0.05


class SoakError(Exception):
    """No unit could be connected or it never streamed (exit status 1)."""


@dataclass(frozen=True)
class SoakOptions:
    seconds: float
    rate_hz: int = 200
    mode: str = "raw"  # "raw": heading + raw axes; "heading": heading only
    write: bool = False


class PaintCounter(QObject):
    """Counts paint events of the widgets it is installed on."""

    def __init__(self) -> None:
        super().__init__()
        self.paints = 0

    def eventFilter(self, _watched: QObject, event: QEvent) -> bool:
        if event.type() == QEvent.Type.Paint:
            self.paints += 1
        return False


def process_cpu_s() -> float:
    """utime + stime of this process (all its threads, not its children), in seconds."""
    with open(f"/proc/{os.getpid()}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _ms(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)) * 1000.0, 2) if values else None


class _LoopLagProbe:
    def __init__(self) -> None:
        self.lag_s: list[float] = []
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + LOOP_PROBE_S
            await asyncio.sleep(LOOP_PROBE_S)
            self.lag_s.append(max(0.0, loop.time() - due))

    async def stop(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


class _GcPauses:
    """The garbage collector's pauses (s) on the GUI thread while the soak runs."""

    def __init__(self) -> None:
        self.pauses_s: list[float] = []
        self._start_s = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, _info: dict[str, int]) -> None:
        if phase == "start":
            self._start_s = time.perf_counter()
        else:
            self.pauses_s.append(time.perf_counter() - self._start_s)

    def stop(self) -> None:
        gc.callbacks.remove(self._on_gc)


class _Frames:
    """Which display ticks painted the heading readout or plot, and how long frames took."""

    def __init__(self, window: MainWindow) -> None:
        self.window = window
        self.counter = PaintCounter()
        for widget in window.heading_plot.painted_widgets():
            widget.installEventFilter(self.counter)
        self.painted_ticks = 0
        self._last_paints = 0
        window.timer.frame_s.clear()
        window.timer.frame_listeners.append(self._on_frame)

    def _on_frame(self) -> None:
        if self.counter.paints != self._last_paints:
            self.painted_ticks += 1
            self._last_paints = self.counter.paints

    def stop(self) -> None:
        self.window.timer.frame_listeners.remove(self._on_frame)

    def frames_s(self) -> list[float]:
        return list(self.window.timer.frame_s)


async def _wait_streaming(window: MainWindow) -> StreamSession:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + FIRST_SAMPLE_TIMEOUT_S
    while loop.time() < deadline:
        session = window.controller.session
        if session is not None and session.stats().received > 0:
            return session
        await asyncio.sleep(0.05)
    raise SoakError(
        f"no unit streamed within {FIRST_SAMPLE_TIMEOUT_S:g} s on the "
        f"{window.controller.link_description}"
    )


def _min_window_px(window: MainWindow) -> tuple[int, int]:
    size, hint = window.minimumSize(), window.minimumSizeHint()
    return max(size.width(), hint.width()), max(size.height(), hint.height())


class _Write:
    """With --soak-write: write the calibration once the verdict allows it, timed."""

    def __init__(self, window: MainWindow) -> None:
        self.window = window
        self.writeback_ms: float | None = None
        self.ok: bool | None = None
        self._task: asyncio.Task[Any] | None = None

    def poll(self) -> None:
        c = self.window.controller
        if self._task is not None or c.calibrator.accepted is None or not c.streaming:
            return
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        start_s = time.perf_counter()
        report = await self.window.controller.write_calibration()
        self.writeback_ms = round((time.perf_counter() - start_s) * 1000.0, 1)
        self.ok = report.ok if report is not None else False

    async def finish(self) -> None:
        if self._task is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._task, 30.0)


async def run_soak(window: MainWindow, options: SoakOptions) -> dict[str, Any]:
    """Run the soak on a shown `window` (see module docstring); SoakError if nothing streamed."""
    window.stream_controls.set_request(options.rate_hz, raw=options.mode == "raw")
    await window.start_up()
    session = await _wait_streaming(window)
    sessions: dict[int, StreamSession] = {id(session): session}
    ticks0 = window.timer.ticks
    probe = _LoopLagProbe()
    gc_pauses = _GcPauses()
    frames = _Frames(window)
    controller = window.controller
    controller.status_read_s.clear()
    notices0 = window.link_banner.notices
    writer = _Write(window) if options.write else None
    min_w, min_h = _min_window_px(window)
    loop = asyncio.get_running_loop()
    cpu0_s, wall0_s = process_cpu_s(), loop.time()
    tabs = window.tabs.count()
    share_s = options.seconds / tabs
    for tab in range(tabs):
        window.tabs.setCurrentIndex(tab)
        tab_end = wall0_s + share_s * (tab + 1)
        while loop.time() < tab_end:
            await asyncio.sleep(min(POLL_S, max(0.0, tab_end - loop.time())))
            if controller.session is not None:
                sessions.setdefault(id(controller.session), controller.session)
                if controller.streaming:
                    w, h = _min_window_px(window)
                    min_w, min_h = max(min_w, w), max(min_h, h)
            if writer is not None:
                writer.poll()
    cpu_pct = (process_cpu_s() - cpu0_s) / (loop.time() - wall0_s) * 100.0
    fps = frames.painted_ticks / (loop.time() - wall0_s)
    ticks_per_s = (window.timer.ticks - ticks0) / (loop.time() - wall0_s)
    await probe.stop()
    gc_pauses.stop()
    frames.stop()
    if writer is not None:
        await writer.finish()
    stats = [s.stats() for s in sessions.values()]
    latency = [st.latency_ms_p99 for st in stats if math.isfinite(st.latency_ms_p99)]
    reads = list(controller.status_read_s)
    frame_s = frames.frames_s()
    result: dict[str, Any] = {
        "fps": round(fps, 1),
        "ticks_per_s": round(ticks_per_s, 1),
        "frame_ms_p50": _ms(frame_s, 50),
        "frame_ms_p99": _ms(frame_s, 99),
        "loop_lag_ms_p99": _ms(probe.lag_s, 99),
        "cpu_pct": round(cpu_pct, 1),
        "received": sum(st.received for st in stats),
        "lost": sum(st.lost for st in stats),
        "latency_ms_p99": round(max(latency), 2) if latency else None,
        "gatt_read_ms_p50": _ms(reads, 50),
        "gatt_read_ms_max": round(max(reads) * 1000.0, 2) if reads else None,
        "gc_ms_max": round(max(gc_pauses.pauses_s, default=0.0) * 1000.0, 2),
        "min_window_px": [min_w, min_h],
        "reconnects": sum(s.reconnects for s in sessions.values()),
        "link_lost_notices": window.link_banner.notices - notices0,
        "rate_hz": options.rate_hz,
        "mode": options.mode,
        "seconds": options.seconds,
        "tabs": [window.tabs.tabText(i) for i in range(tabs)],
    }
    if writer is not None:
        result["writeback_ms"] = writer.writeback_ms
        result["writeback_ok"] = writer.ok
    return result
