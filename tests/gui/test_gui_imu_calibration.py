"""The studio's IMU calibration tab with the real window (offscreen Qt, qasync loop): the
six-position procedure driven by a six-face recording of a board with accelerometer errors
played through the replay source, and by the emulated unit's live six-face stream at 200 Hz;
the faces it detects, the verdicts and figures against the emulator's truth, Save (files and
records, as `calibrate --sensor accel|gyro --out`), and Write to unit (read back from the unit)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pytestqt.qtbot import QtBot

from compass_studio.files import calfile
from compass_studio.files.recording import write_raw_recording
from compass_studio.files.records import RecordStore
from compass_studio.gui.imu_calibration import ImuResult, save_paths
from compass_studio.gui.imu_panel import NO_WRITER_TIP
from compass_studio.gui.imu_procedure import FACE_ORDER
from compass_studio.gui.main_window import MainWindow
from compass_studio.gui.options import GuiOptions
from firmware_sim.world.board import BoardDistortion
from firmware_sim.world.physics import simulate
from protocol import STANDARD_GRAVITY_MPS2
from protocol.status import StatusFlags
from tests.support.cli import raw_from_sim

from .conftest import close_window, open_window, wait_until

pytest.importorskip("firmware_sim.device.unit")

SEED = 4


def _six_face_recording(path: Path, board: BoardDistortion) -> Path:
    rec = simulate("six-face", rate_hz=50.0, duration_s=38.0, seed=SEED, board=board)
    raw = raw_from_sim(rec)
    raw.metadata["serial"] = "0x00000A11"
    write_raw_recording(path, raw)
    return path


def _check_against_truth(result: ImuResult, board: BoardDistortion) -> None:
    accel, gyro = result.accel, result.gyro
    assert accel.verdict.value == "good", accel.reasons
    assert accel.positions_seen == 6 and set(accel.faces) == set(FACE_ORDER)
    bias_error = np.abs(np.array(accel.bias_mps2) - board.accel_bias_mps2).max()
    scale = np.array(accel.scale)
    # the emulator's world has standard gravity; the scale maps onto the gravity used (the
    # site's when one is set: the emulated unit's, with --sim)
    expected_diagonal = np.diag(board.accel_scale) * result.gravity_mps2 / STANDARD_GRAVITY_MPS2
    diagonal_error = np.abs(np.diag(scale) - expected_diagonal).max()
    gyro_error = np.abs(np.array(gyro.bias_radps) - board.gyro_bias_radps).max() if gyro else 0
    print(
        f"\naccel bias error {bias_error:.5f} m/s^2, scale diagonal error "
        f"{100 * diagonal_error:.3f} %, gyro bias error {1e3 * gyro_error:.4f} mrad/s"
    )
    # six faces fix the bias and the diagonal (the 0.5 % cross-axis terms stay unfitted)
    assert bias_error < 0.02, bias_error
    assert diagonal_error < 0.003, diagonal_error
    assert gyro is not None and gyro.verdict.value == "good", result.gyro_problem
    assert gyro.still_s >= 5.0
    assert gyro_error < 5e-4, gyro_error
    assert all(0.0 < n < 0.05 for n in gyro.noise_radps)


async def test_six_face_replay_guides_computes_saves_and_writes_only_to_a_unit(
    qtbot: QtBot, tmp_path: Path
) -> None:
    board = BoardDistortion.for_unit(SEED).with_accel_errors(SEED)
    path = _six_face_recording(tmp_path / "six-face.csv", board)
    window: MainWindow = open_window(GuiOptions(), size_px=(1366, 740))
    c, panel = window.controller, window.imu_panel
    try:
        window.tabs.setCurrentWidget(panel)
        assert not panel.write_button.isEnabled()  # nothing computed, no unit
        assert panel.write_button.toolTip() != NO_WRITER_TIP  # the unit's writer is connected
        assert not panel.save_button.isEnabled() and not panel.compute_button.isEnabled()
        source = await window.open_recording(path)
        assert source is not None
        window.seek_replay(0.0)
        panel.start_button.click()
        assert c.imu.procedure.started and panel.start_button.text() == "Start over"
        bar = window.replay_bar
        bar.speed_combo.setCurrentIndex(bar.speed_combo.findText("x4"))

        # mid-procedure: the guide names the next face and says when the unit moves
        await wait_until(lambda: len(c.imu.procedure.view().done) >= 2, 60, "two faces done")
        view = c.imu.procedure.view()
        assert view.next_face in FACE_ORDER and view.next_face not in view.done
        await wait_until(lambda: "moving" in panel.motion.text(), 30, "moving shown")
        assert panel.headline.text().startswith("Next: ")

        await wait_until(lambda: c.imu.result is not None, 60, "the IMU calibration")
        result = c.imu.result
        assert result is not None
        assert c.imu.procedure.view().complete
        _check_against_truth(result, board)
        await wait_until(lambda: panel.result is result, 5, "result shown")
        assert panel.accel_verdict.text() == "good" and panel.gyro_verdict.text() == "good"
        assert "positions seen" in panel.accel_figures.text()
        assert all(chip.text().startswith("✔") for chip in panel.chips.values())
        assert result.serial == 0x0A11 and "replaying" in result.source

        # Save: one file per sensor, as calibrate --sensor accel|gyro --out, and a record each
        assert panel.save_button.isEnabled()
        saved = await window.save_imu_calibration(tmp_path / "imu.json")
        assert saved is not None and all(not s.failures for s in saved)
        accel_path, gyro_path = save_paths(tmp_path / "imu.json")
        accel_file = calfile.load_inertial(accel_path)
        gyro_file = calfile.load_inertial(gyro_path)
        assert accel_file.sensor == "accel" and accel_file.figures["verdict"] == "good"
        assert accel_file.figures["bias_mps2"] == [round(v, 6) for v in result.accel.bias_mps2]
        assert accel_file.figures["positions_seen"] == 6 and accel_file.serial == 0x0A11
        assert gyro_file.sensor == "gyro" and gyro_file.figures["still_s"] > 5.0
        with RecordStore(None) as store:
            records = store.list()
        assert sorted(r.sensor or "" for r in records) == ["accel", "gyro"]
        assert all(r.verdict == "good" and r.serial == 0x0A11 for r in records)

        # Write to unit: a replay has no unit, so nothing is written (with any writer)
        assert not panel.write_button.isEnabled()
        assert await c.write_inertial_calibration() is False
        calls: list[ImuResult] = []

        async def writer(r: ImuResult) -> Any:
            calls.append(r)
            return "test writer"

        c.set_inertial_writer(writer)
        assert not panel.write_button.isEnabled()
        assert await c.write_inertial_calibration() is False
        assert calls == []
        c.set_inertial_writer(None)
        assert panel.write_button.toolTip() == NO_WRITER_TIP

        # Start over forgets the result
        panel.start_button.click()
        await asyncio.sleep(0.2)
        assert c.imu.result is None and panel.result is None
        assert not panel.save_button.isEnabled()
    finally:
        await close_window(window)


async def test_live_six_face_stream_at_200_hz(qtbot: QtBot, tmp_path: Path) -> None:
    window: MainWindow = open_window(
        GuiOptions(sim=True, scenario="six-face", auto_connect=True), size_px=(1366, 740)
    )
    c, panel = window.controller, window.imu_panel
    try:
        window.stream_controls.set_request(200, raw=True)
        await window.start_up()
        await wait_until(lambda: c.streaming, 20, "streaming")
        window.tabs.setCurrentWidget(panel)
        panel.start_button.click()
        # one six-face cycle is 36 s; the procedure may start anywhere in it
        await wait_until(lambda: c.imu.result is not None, 150, "the IMU calibration")
        result = c.imu.result
        assert result is not None
        _check_against_truth(result, BoardDistortion.for_unit(0))
        assert c.feed.missed == 0
        assert c.unit_status is not None and result.serial == c.unit_status.serial
        assert panel.accel_verdict.text() == "good"
        # the window still fits a 1366x768 laptop with the tab; the figures scroll inside the
        # tab rather than widen the window (its minimum is the other tabs')
        minimum = window.minimumSize().expandedTo(window.minimumSizeHint())
        assert minimum.width() <= 1366 and minimum.height() <= 740
        body = panel.widget().minimumSizeHint()
        hint = panel.minimumSizeHint()
        assert hint.width() < body.width() and hint.height() < body.height()

        # saved before the write: each sensor's record not written yet
        saved = await window.save_imu_calibration(tmp_path / "imu.json")
        assert saved is not None and all(not s.failures and not s.written for s in saved)

        # Write to unit: the unit's write-back (write, read back, compare, commit), the
        # accelerometer's then the gyroscope's, each keeping the other part
        await wait_until(lambda: panel.write_button.isEnabled(), 10, "Write to unit enabled")
        assert panel.write_button.toolTip() != NO_WRITER_TIP
        panel.write_button.click()
        await wait_until(lambda: "written" in panel.reasons.text(), 30, "the answer shown")
        assert "not written" not in panel.reasons.text(), panel.reasons.text()
        assert c.session is not None
        stored = await c.session.compass.read_inertial_calibration()
        assert stored.accel_model != 0 and stored.gyro_model == 1
        np.testing.assert_allclose(stored.accel_bias_mps2, result.accel.bias_mps2, atol=1e-5)
        assert result.gyro is not None
        np.testing.assert_allclose(stored.gyro_bias_radps, result.gyro.bias_radps, atol=1e-6)
        status = await c.session.read_status()
        assert not status.flags & StatusFlags.CALIBRATION_UNCOMMITTED
        # the records saved before now say written, and so do those saved after
        with RecordStore(None) as store:
            assert sorted((r.sensor, r.written) for r in store.list()) == [
                ("accel", True),
                ("gyro", True),
            ]
        again = await window.save_imu_calibration(tmp_path / "imu-again.json")
        assert again is not None and all(s.written for s in again)
    finally:
        await close_window(window)
