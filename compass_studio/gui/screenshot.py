"""Make a screenshot of the studio streaming the emulated unit: `python -m
compass_studio.gui.screenshot OUT.png [--seconds S] [--tab ellipsoid|raw|interference]`.

Owns the screenshot job (used for assets/screenshot-*.png and by the Xvfb GL test). Runs the
real application stack on one qasync loop: the main window, --sim link, scan -> connect ->
stream for `--seconds` of figure-eight, then grabs the window to a PNG and prints one JSON line
(out, platform, gl_active, gl_reason, verdict, link, received, lost, raw_lost, rate_hz,
latency_ms_p50/p99, gl_geometry). The emulated unit runs in a second process as with
`compass-studio --sim`; `--in-process` keeps it on the GUI thread (to compare losses). Use it
under Xvfb with the xcb platform to include the 3D view; offscreen it still works, without 3D.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any

TABS = {"raw": 0, "ellipsoid": 1, "interference": 2, "3d": 3}


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m compass_studio.gui.screenshot")
    parser.add_argument("out", type=Path, help="PNG file to write")
    parser.add_argument("--seconds", type=float, default=14.0, help="stream this long first")
    parser.add_argument("--tab", choices=sorted(TABS), default="ellipsoid")
    parser.add_argument("--size", default="1600x980", help="window size WxH")
    parser.add_argument("--scenario", default=None, help="emulated unit's motion")
    parser.add_argument("--no-gl", action="store_true", help="leave the 3D view out")
    parser.add_argument(
        "--in-process", action="store_true", help="emulated unit on the GUI thread (comparison)"
    )
    parser.add_argument(
        "--link-lost",
        action="store_true",
        help="kill the emulator process after --seconds and grab the link-lost banner",
    )
    return parser.parse_args(argv)


async def _shoot(args: argparse.Namespace) -> dict[str, Any]:
    from PySide6.QtWidgets import QApplication

    from compass_studio.gui.main_window import MainWindow
    from compass_studio.gui.options import GuiOptions

    width, height = (int(v) for v in args.size.lower().split("x"))
    window = MainWindow(
        GuiOptions(
            sim=True,
            scenario=args.scenario,
            auto_connect=True,
            sim_process=not args.in_process,
        ),
        allow_gl=not args.no_gl,
    )
    window.resize(width, height)
    if TABS[args.tab] >= window.tabs.count():
        raise SystemExit(f"tab {args.tab} is not available here: {window.gl_reason}")
    window.tabs.setCurrentIndex(TABS[args.tab])
    window.show()
    try:
        await window.start_up()
        await asyncio.sleep(args.seconds)
        if args.link_lost:
            await _lose_link(window)
        await asyncio.sleep(0.3)  # let the display timer draw once more
        args.out.parent.mkdir(parents=True, exist_ok=True)
        image = window.grab().toImage()
        if not image.save(str(args.out), quality=0):  # PNG: 0 = smallest file
            raise SystemExit(f"could not write {args.out}")
        c = window.controller
        snap = c.calibrator.snapshot
        stats = c.session.stats() if c.session else None
        view3d = window.ellipsoid_3d
        geometry = None
        if view3d is not None and view3d.isVisible():
            gl_view = view3d.view
            top_left = gl_view.mapTo(window, gl_view.rect().topLeft())
            geometry = [top_left.x(), top_left.y(), gl_view.width(), gl_view.height()]
        return {
            "out": str(args.out),
            "platform": QApplication.platformName(),
            "gl_active": view3d is not None,
            "gl_reason": window.gl_reason,
            "gl_points": view3d.points_drawn if view3d is not None else 0,
            "gl_geometry": geometry,
            "verdict": snap.report.verdict.value if snap else None,
            "link": c.link_description,
            "received": stats.received if stats else 0,
            "lost": stats.lost if stats else 0,
            "raw_lost": stats.raw_lost if stats else 0,
            "rate_hz": round(stats.rate_hz, 2) if stats else None,
            "latency_ms_p50": round(stats.latency_ms_p50, 2) if stats else None,
            "latency_ms_p99": round(stats.latency_ms_p99, 2) if stats else None,
        }
    finally:
        await window.controller.close()
        window.close()


async def _lose_link(window: Any) -> None:
    """Kill the emulator process (as a crash would) and wait for the banner to show."""
    link = window.controller.link
    if link is None or link.process_id is None:
        raise SystemExit("--link-lost needs the emulated unit in its own process")
    os.kill(link.process_id, signal.SIGKILL)
    for _ in range(100):
        await asyncio.sleep(0.05)
        if window.link_banner.isVisible():
            return
    raise SystemExit("the link-lost banner did not appear within 5 s")


def main(argv: list[str] | None = None) -> int:
    import qasync
    from PySide6.QtWidgets import QApplication

    args = _parse(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    app = QApplication.instance() or QApplication(sys.argv[:1])
    loop = qasync.QEventLoop(app)
    asyncio.set_event_loop(loop)
    with loop:
        result = loop.run_until_complete(_shoot(args))
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
