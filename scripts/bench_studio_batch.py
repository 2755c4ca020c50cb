"""The studio's batch benchmark: K emulated units (`--sim --units K`, the emulator in its own
process, as `compass-studio --sim --units K` runs it) calibrated in one Run batch, in a real
window (offscreen Qt platform), with "write when accepted".

Run with `.venv/bin/python scripts/bench_studio_batch.py [--units K] [--seconds S]`. Prints one
JSON line: the studio process's CPU (utime + stime from /proc over the batch, % of one core,
the emulator's process excluded), the tiles' refresh cost (ms per refresh of every tile,
p50/p99, and how many refreshes), the display ticks per second of the window while the batch
ran, the units' raw samples received and lost (summed over the units, from each unit's
result), the verdicts, written and failed counts, and the machine's load average. Nothing is
asserted; the figures are for the README's table.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TAMPERE = (61.4978, 23.7610)


def _cpu_s() -> float:
    fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _bench(units: int, seconds: float, tmp: Path) -> dict[str, Any]:
    from compass_studio.gui.batch_tiles import BatchPanel
    from compass_studio.gui.main_window import MainWindow
    from compass_studio.gui.options import GuiOptions

    refresh_ms: list[float] = []
    original = BatchPanel.refresh

    def timed(panel: BatchPanel) -> None:
        start = time.perf_counter()
        original(panel)
        if panel.runner.running and panel.isVisible():
            refresh_ms.append(1000.0 * (time.perf_counter() - start))

    BatchPanel.refresh = timed  # type: ignore[method-assign]
    options = GuiOptions(sim=True, units=units, location=TAMPERE, sim_nvm_dir=tmp / "nvm")
    window = MainWindow(options, allow_gl=False)
    window.resize(1366, 740)
    window.show()
    try:
        await window.start_up()
        panel = window.batch_panel
        window.tabs.setCurrentWidget(panel)
        panel.duration.setValue(int(seconds))
        panel.write_box.setChecked(True)
        panel.start_batch()
        while not all(t.text("link") == "live" for t in panel.tiles.values()) or (
            len(panel.tiles) < units
        ):
            await asyncio.sleep(0.1)
        cpu0, wall0, ticks0 = _cpu_s(), time.monotonic(), window.ticks
        while panel.runner.running:
            await asyncio.sleep(0.1)
        cpu_s, wall_s = _cpu_s() - cpu0, time.monotonic() - wall0
        ticks = window.ticks - ticks0
        summary = panel.runner.summary
        assert summary is not None, window.message.text()
        ms = np.array(refresh_ms)
        return {
            "units": units,
            "duration_s": seconds,
            "cpu_pct": round(100.0 * cpu_s / wall_s, 1),
            "display_ticks_per_s": round(ticks / wall_s, 1),
            "tile_refresh_ms_p50": round(float(np.percentile(ms, 50)), 2),
            "tile_refresh_ms_p99": round(float(np.percentile(ms, 99)), 2),
            "tile_refreshes": int(ms.size),
            "received": sum(u.received for u in summary.units),
            "lost": sum(u.lost for u in summary.units),
            "verdicts": {v: summary.count(v) for v in ("good", "acceptable", "poor", "refused")},
            "written": summary.written,
            "failed": summary.failed,
            "load_avg_1min": os.getloadavg()[0],
        }
    finally:
        await window.controller.close()
        window.close()


def main() -> int:
    import qasync
    from PySide6.QtWidgets import QApplication

    parser = argparse.ArgumentParser(prog="bench_studio_batch.py")
    parser.add_argument("--units", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=30.0, help="each unit's stream")
    args = parser.parse_args()
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    with tempfile.TemporaryDirectory(prefix="compass-batch-bench-") as tmp:
        os.environ["COMPASS_STUDIO_RECORDS_URL"] = f"sqlite:///{Path(tmp) / 'records.sqlite3'}"
        os.environ["COMPASS_STUDIO_SETTINGS"] = str(Path(tmp) / "settings.ini")
        app = QApplication.instance() or QApplication(sys.argv[:1])
        loop = qasync.QEventLoop(app)
        asyncio.set_event_loop(loop)
        with loop:
            result = loop.run_until_complete(_bench(args.units, args.seconds, Path(tmp)))
    sys.stdout.write(json.dumps(result, separators=(",", ":")) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
