"""Screenshots of the studio's heading tools, replay, records browser and batch, and its QA
report, and its IMU calibration: `python -m compass_studio.gui.screenshot_studio
rose|replay|records|qa-report|batch|imu OUT [--seconds S] [--size WxH] [--units K]`.

Owns the screenshot jobs (for assets/). Runs the real application stack on one qasync
loop, as `gui.screenshot` does:
- `rose`: the emulated unit streaming (figure-eight), true north at Tampere; grabs the heading
  view (readout, compass rose, plot) and the whole window beside it (`OUT-window.png`);
- `replay`: a figure-eight recording made by the emulator's physics, opened and played at x2
  through the firmware; grabs the window with the replay controls;
- `records`: the emulated unit calibrated live and written twice (two records in a private
  store under a temporary directory); the records browser with both side by side;
- `qa-report`: the emulated unit calibrated live (figure-eight) and written back, its motion
  switched to magnet-approach and streamed for `--seconds`, then File, Export QA report's
  work: OUT is the PDF (its CSV beside it);
- `batch`: `--units` emulated units (default 8) in the emulator's second process, Unit, Run batch
  with "write when accepted"; `--seconds` into the batch the third tile is clicked (its unit in
  the full views) and the window grabbed with the Batch tab showing;
- `imu`: the emulated unit streaming its six-face motion at 200 Hz, the IMU calibration tab's
  procedure started; the window grabbed mid-procedure (three faces done: `OUT-mid.png`) and
  when the calibration is in (OUT).
Prints one JSON line (out, platform, what was shown).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TAMPERE = (61.4978, 23.7610)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m compass_studio.gui.screenshot_studio")
    parser.add_argument("what", choices=("rose", "replay", "records", "qa-report", "batch", "imu"))
    parser.add_argument("out", type=Path, help="PNG file to write (qa-report: the PDF)")
    parser.add_argument("--seconds", type=float, default=12.0, help="stream or play this long")
    parser.add_argument("--size", default="1366x740", help="window size WxH")
    parser.add_argument("--units", type=int, default=8, help="batch: emulated units")
    return parser.parse_args(argv)


def _save(widget: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not widget.grab().toImage().save(str(path), quality=0):
        raise SystemExit(f"could not write {path}")


async def _wait(condition: Any, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            return False
        await asyncio.sleep(0.1)
    return True


def _figure_eight_recording(path: Path, seconds: float) -> Path:
    import numpy as np

    from compass_studio.files.recording import RawRecording, write_raw_recording
    from firmware_sim.world.physics import simulate

    rec = simulate("figure-eight", rate_hz=50.0, duration_s=seconds, seed=5)
    n = rec.t_s.shape[0]
    meta = {
        "source": "firmware_sim physics (figure-eight), for a screenshot",
        "serial": "0x00000A11",
        "rate": "50",
        "filter": "on",
        "tilt": "accel",
        "location": f"{TAMPERE[0]},{TAMPERE[1]}",
        "date": "2026-12-19",
    }
    raw = RawRecording(rec.t_s, rec.accel_mps2, np.full((n, 3), math.nan), rec.mag_ut, meta)
    write_raw_recording(path, raw)
    return path


async def _shoot(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    from PySide6.QtWidgets import QApplication

    from compass_studio.gui.main_window import MainWindow
    from compass_studio.gui.north import North
    from compass_studio.gui.options import GuiOptions

    width, height = (int(v) for v in args.size.lower().split("x"))
    live = args.what in ("rose", "records", "qa-report")
    options = GuiOptions(sim=live, auto_connect=live, location=TAMPERE, sim_nvm_dir=tmp / "nvm")
    if args.what == "batch":
        options = GuiOptions(sim=True, units=args.units, location=TAMPERE, sim_nvm_dir=tmp / "nvm")
    if args.what == "imu":  # no site: the emulator's world has standard gravity
        options = GuiOptions(
            sim=True, auto_connect=True, scenario="six-face", sim_nvm_dir=tmp / "nvm"
        )
    window = MainWindow(options, allow_gl=False)
    window.resize(width, height)
    window.show()
    result: dict[str, Any] = {"out": str(args.out), "platform": QApplication.platformName()}
    try:
        if args.what == "rose":
            window.north_control.set_choice(North.TRUE)
            await window.start_up()
            await asyncio.sleep(args.seconds)
            _save(window.heading_plot, args.out)
            _save(window, args.out.with_name(args.out.stem + "-window.png"))
            result["readout"] = window.heading_plot.readout.text()
            result["north"] = window.heading_plot.north.describe()
        elif args.what == "replay":
            path = _figure_eight_recording(tmp / "figure-eight-field.csv", 90.0)
            source = await window.open_recording(path)
            if source is None:
                raise SystemExit(f"replay failed: {window.message.text()}")
            bar = window.replay_bar
            bar.speed_combo.setCurrentIndex(bar.speed_combo.findText("x2"))
            await asyncio.sleep(args.seconds)
            bar.play_button.click()  # paused: the controls show Play and the position
            await asyncio.sleep(0.4)
            _save(window, args.out)
            snap = window.controller.calibrator.snapshot
            result["position_s"] = round(source.position_s, 1)
            result["verdict"] = snap.report.verdict.value if snap else None
        elif args.what == "qa-report":
            result.update(await _qa_report(window, args))
        elif args.what == "batch":
            result.update(await _batch(window, args))
        elif args.what == "imu":
            result.update(await _imu(window, args))
        else:
            result.update(await _records(window, args))
    finally:
        await window.controller.close()
        window.close()
    return result


async def _records(window: Any, args: argparse.Namespace) -> dict[str, Any]:
    from PySide6.QtCore import QItemSelectionModel

    c = window.controller
    await window.start_up()
    written = 0
    for _ in range(2):
        if not await _wait(lambda: c.calibrator.accepted is not None, 60.0):
            break
        wb = await c.write_calibration()
        written += int(bool(wb and wb.ok))
        await asyncio.sleep(1.0)
    browser = window.open_records_browser()  # loads the connected unit's records
    await _wait(lambda: "calibration(s)" in browser.status.text(), 20.0)
    records = browser.records
    if len(records) > 1:
        flags = QItemSelectionModel.SelectionFlag.Select | QItemSelectionModel.SelectionFlag.Rows
        browser.table.selectionModel().select(browser.table.model().index(1, 0), flags)
    await asyncio.sleep(args.seconds / 10.0)
    _save(browser, args.out)
    return {"records": len(records), "written": written}


async def _batch(window: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Run batch on every unit (write when accepted), a tile clicked, the window grabbed."""
    await window.start_up()
    panel = window.batch_panel
    panel.write_box.setChecked(True)
    panel.duration.setValue(int(args.seconds) + 20)
    panel.station_edit.setText("line-1")
    panel.operator_edit.setText("ana")
    window.menu_actions["batch"].trigger()
    if not await _wait(lambda: len(panel.tiles) == args.units, 60.0):
        raise SystemExit(f"batch: {len(panel.tiles)} tiles: {window.message.text()}")
    await asyncio.sleep(args.seconds)
    tiles = list(panel.tiles.values())
    panel.runner.focus(tiles[min(2, len(tiles) - 1)].address)
    window.tabs.setCurrentWidget(window.ellipsoid_view)  # a few frames of the unit in focus
    await asyncio.sleep(2.0)
    window.tabs.setCurrentWidget(panel)
    await asyncio.sleep(1.5)  # the tiles' clock
    _save(window, args.out)
    shown = {t.text("serial"): (t.text("link"), t.text("verdict")) for t in tiles}
    panel.runner.stop()
    await _wait(lambda: not panel.runner.running, 20.0)
    return {"tiles": len(tiles), "shown": shown}


async def _imu(window: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Stream six-face at 200 Hz, Start the procedure; grab mid-way and at the end."""
    c, panel = window.controller, window.imu_panel
    window.stream_controls.set_request(200, raw=True)
    await window.start_up()
    if not await _wait(lambda: c.streaming, 30.0):
        raise SystemExit(f"imu: not streaming: {window.message.text()}")
    window.tabs.setCurrentWidget(panel)
    panel.start_button.click()
    if not await _wait(lambda: len(c.imu.procedure.view().done) >= 3, 120.0):
        raise SystemExit(f"imu: three faces not done: {window.message.text()}")
    await asyncio.sleep(1.5)  # into the next move or hold
    _save(window, args.out.with_name(args.out.stem + "-mid.png"))
    mid = c.imu.procedure.view()
    if not await _wait(lambda: c.imu.result is not None, 120.0):
        raise SystemExit(f"imu: no calibration: {window.message.text()}")
    await asyncio.sleep(0.5)
    _save(window, args.out)
    r = c.imu.result
    return {
        "mid_done": list(mid.done),
        "mid_next": mid.next_face,
        "accel": r.accel.verdict.value,
        "gyro": r.gyro.verdict.value if r.gyro else None,
        "bias_mps2": [round(v, 4) for v in r.accel.bias_mps2],
        "missed": c.feed.missed,
    }


async def _qa_report(window: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Calibrate on a figure-eight and write it back, switch the emulated motion to
    magnet-approach (File, Unit panel: the motion box), stream while the interference history
    fills, then File, Export QA report."""
    c = window.controller
    await window.start_up()
    if not await _wait(lambda: c.calibrator.accepted is not None, 90.0):
        raise SystemExit(f"no fit accepted: {window.message.text()}")
    await asyncio.sleep(3.0)  # a few more refits on more samples
    wb = await c.write_calibration()
    window.device_panel.scenario_combo.setCurrentText("magnet-approach")
    await _wait(lambda: c.link is None and not window.device_panel.units, 20.0)
    window.device_panel.scan_button.click()
    await _wait(lambda: window.device_panel.table.rowCount() == 1 and not c.busy.value, 20.0)
    window.device_panel.connect_button.click()
    await _wait(lambda: c.connected and c.unit_status is not None and not c.busy.value, 30.0)
    window.stream_controls.start_button.click()
    await _wait(lambda: c.streaming, 10.0)
    await asyncio.sleep(args.seconds)
    note = (
        "Made in the studio: the emulated unit calibrated on a figure-eight and written back, "
        f"then its motion switched to magnet-approach and streamed for {args.seconds:g} s "
        "while the interference history recorded the magnet's passes."
    )
    pdf = await c.export_qa_report(args.out, note)
    if pdf is None:
        raise SystemExit(f"QA report failed: {window.message.text()}")
    segments = c.interference_log.history.segments
    return {
        "written": bool(wb and wb.ok),
        "segments": len(segments),
        "flagged_pct": round(c.interference_log.history.flagged_pct, 1),
        "pdf": str(pdf),
    }


def main(argv: list[str] | None = None) -> int:
    import qasync
    from PySide6.QtWidgets import QApplication

    args = _parse(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="compass-shot-") as tmp:
        # a private record store and settings: a screenshot never touches the user's
        os.environ["COMPASS_STUDIO_RECORDS_URL"] = f"sqlite:///{Path(tmp) / 'records.sqlite3'}"
        os.environ["COMPASS_STUDIO_SETTINGS"] = str(Path(tmp) / "settings.ini")
        app = QApplication.instance() or QApplication(sys.argv[:1])
        loop = qasync.QEventLoop(app)
        asyncio.set_event_loop(loop)
        with loop:
            result = loop.run_until_complete(_shoot(args, Path(tmp)))
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
