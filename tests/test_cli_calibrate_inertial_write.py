"""`compass-studio calibrate --sensor accel|gyro --write` through the installed console script:
the emulated unit with accelerometer errors calibrated, written and confirmed; the firmware's
tilt with the written calibration closer to the truth; a reboot of `serve` keeps both parts."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from compass_studio.device.link import LinkSpec, open_link
from compass_studio.device.session import StreamSession
from firmware_sim.device.heading_accuracy import accel_tilt_error_deg
from firmware_sim.device.nvm import Nvm, nvm_file_name
from firmware_sim.world.board import BoardDistortion
from protocol import InertialCalibration
from tests.support.cli import run_cli

SERIAL = 0x0A11


def test_a_failed_write_back_is_exit_1_with_written_false(tmp_path: Path) -> None:
    """Too short to see six faces: refused, so nothing is written (exit 1, as for mag)."""
    url = f"sqlite:///{tmp_path / 'records.db'}"
    args = ("calibrate", "--sim", "--accel-errors", "--sensor", "accel", "--write")
    proc, _ = run_cli(*args, "--duration", "5", "--json", "--records", url, timeout_s=120.0)
    assert proc.returncode == 1
    result = json.loads(proc.stdout.splitlines()[-1])
    assert result["verdict"] == "refused" and result["written"] is False
    assert "not written" in proc.stderr


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _serve(port: int, nvm_dir: Path) -> subprocess.Popen[str]:
    serve = subprocess.Popen(
        [
            sys.executable, "-m", "firmware_sim", "serve", "--hci", f"tcp-server:127.0.0.1:{port}",
            "--scenario", "six-face", "--accel-errors", "--nvm-dir", str(nvm_dir),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )  # fmt: skip
    assert serve.stdout is not None
    assert serve.stdout.readline().startswith("listening on")
    return serve


def _stop(serve: subprocess.Popen[str]) -> None:
    serve.terminate()
    serve.wait(timeout=20)
    if serve.stdout is not None:
        serve.stdout.close()


async def _read_unit(moniker: str) -> InertialCalibration:
    async with open_link(LinkSpec(hci=moniker)) as link:
        session = StreamSession(link)
        try:
            await session.connect(timeout_s=20.0)
            return await session.compass.read_inertial_calibration()
        finally:
            await session.close()


def test_both_parts_written_are_applied_and_survive_a_reboot_of_serve(tmp_path: Path) -> None:
    """Over a real HCI socket: the gyroscope written, then the accelerometer (the gyroscope's
    bias kept), close to the board's truth and applied by the firmware; `serve` restarted on
    the same NVM folder, and the unit reads both back."""
    port = _free_port()
    moniker = f"tcp-client:127.0.0.1:{port}"
    url = f"sqlite:///{tmp_path / 'records.db'}"
    serve = _serve(port, tmp_path)
    try:
        results = {}
        for sensor, duration in (("gyro", "14"), ("accel", "40")):
            proc, _ = run_cli(
                "calibrate", "--hci", moniker, "--sensor", sensor, "--write",
                "--duration", duration, "--json", "--records", url, timeout_s=240.0,
            )  # fmt: skip
            assert proc.returncode == 0, proc.stderr
            results[sensor] = json.loads(proc.stdout.splitlines()[-1])
            assert results[sensor]["written"] is True
    finally:
        _stop(serve)
    accel = results["accel"]
    assert accel["model"] == 7  # six faces: bias and a diagonal scale
    assert accel["verdict"] == "good"
    board = BoardDistortion.for_unit(0).with_accel_errors(0)  # serve's unit (seed 0)
    bias, scale = np.array(accel["bias_mps2"]), np.array(accel["scale"])
    assert np.abs(bias - board.accel_bias_mps2).max() < 0.01
    assert np.abs(np.diag(scale) - np.diag(board.accel_scale)).max() < 0.002
    # what the unit now applies, on that board's tilted still poses; six faces leave the
    # board's cross-axis terms (up to 0.5 %, about 0.3 deg)
    raw, corrected = accel_tilt_error_deg(board), accel_tilt_error_deg(board, bias, scale)
    print(f"\ntilt error: {raw:.3f} deg raw, {corrected:.3f} deg with the written calibration")
    assert raw > 0.5 and corrected < 0.3 and corrected < raw / 3
    stored = Nvm(tmp_path / nvm_file_name(SERIAL), serial=SERIAL).inertial
    serve = _serve(port, tmp_path)  # the unit powers up again
    try:
        held = asyncio.run(_read_unit(moniker))
    finally:
        _stop(serve)
    assert held == stored
    assert (held.accel_model, held.gyro_model) == (7, 1)
    # the JSON's figures are rounded (6 decimals for m/s^2, 8 for rad/s and the scale)
    assert np.allclose(held.accel_bias_mps2, results["accel"]["bias_mps2"], atol=1e-6)
    assert np.allclose(held.accel_scale, results["accel"]["scale"], atol=1e-7)
    assert np.allclose(held.gyro_bias_radps, results["gyro"]["bias_radps"], atol=1e-8)
