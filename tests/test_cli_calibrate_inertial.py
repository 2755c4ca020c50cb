"""`compass-studio calibrate --sensor accel|gyro` through the installed console script: the
emulated board's accelerometer errors and gyro bias recovered from a six-face recording, the
JSON keys, the calibration file, the record, and every refusal."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from compass_studio.files import calfile
from compass_studio.files.recording import write_raw_recording
from compass_studio.files.records import RecordStore
from firmware_sim.world.board import BoardDistortion
from firmware_sim.world.physics import simulate
from tests.support.cli import raw_from_sim, run_cli

SEED = 4


@pytest.fixture(scope="module")
def six_face(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BoardDistortion]:
    board = BoardDistortion.for_unit(SEED).with_accel_errors(SEED)
    rec = simulate("six-face", rate_hz=50.0, duration_s=36.0, seed=SEED, board=board)
    path = tmp_path_factory.mktemp("six") / "six-face.csv"
    write_raw_recording(path, raw_from_sim(rec))
    return path, board


def _records(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'records.db'}"


def test_accel_from_a_six_face_recording(
    six_face: tuple[Path, BoardDistortion], tmp_path: Path
) -> None:
    src, board = six_face
    out = tmp_path / "accel.json"
    url = _records(tmp_path)
    proc, _ = run_cli(
        "calibrate", "--input", src, "--sensor", "accel", "--json", "--out", out, "--records", url
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    assert result["verdict"] == "good"
    assert result["positions_seen"] == 6
    assert result["written"] is False
    bias_error = np.abs(np.array(result["bias_mps2"]) - board.accel_bias_mps2).max()
    scale = np.array(result["scale"])
    assert np.allclose(scale, scale.T)
    # six faces fix bias and the diagonal; the board's 0.5 % cross-axis terms stay unfitted
    diagonal_error = np.abs(np.diag(scale) - np.diag(board.accel_scale)).max()
    print(f"\nbias error {bias_error:.5f} m/s^2, scale diagonal error {100 * diagonal_error:.3f} %")
    assert bias_error < 0.01
    assert diagonal_error < 0.002
    assert result["rms_mps2"] < 0.02
    saved = calfile.load_inertial(out)
    assert saved.sensor == "accel" and saved.figures["bias_mps2"] == result["bias_mps2"]
    with pytest.raises(calfile.CalFileError, match="another sensor"):
        calfile.load(out)  # not a magnetometer calibration
    with RecordStore(url) as store:
        (record,) = store.list()
    assert record.sensor == "accel" and record.verdict == "good" and record.model == 7
    assert record.inertial is not None
    assert json.loads(record.inertial)["bias_mps2"] == result["bias_mps2"]


def test_gyro_bias_and_noise_from_the_holds(
    six_face: tuple[Path, BoardDistortion], tmp_path: Path
) -> None:
    src, board = six_face
    proc, _ = run_cli(
        "calibrate", "--input", src, "--sensor", "gyro", "--json", "--records", _records(tmp_path)
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert set(result) == {"verdict", "bias_radps", "noise_radps", "still_s", "written"}
    assert result["verdict"] == "good"
    assert result["still_s"] >= 20.0
    bias_error = np.abs(np.array(result["bias_radps"]) - board.gyro_bias_radps).max()
    print(f"\ngyro bias error {bias_error:.6f} rad/s")
    assert bias_error < 0.001
    assert all(0.0 < n < 0.05 for n in result["noise_radps"])


def test_a_motion_without_holds_is_refused_and_recorded(tmp_path: Path) -> None:
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=10.0, seed=1)
    src = tmp_path / "moving.csv"
    write_raw_recording(src, raw_from_sim(rec))
    url = _records(tmp_path)
    for sensor in ("accel", "gyro"):
        proc, _ = run_cli("calibrate", "--input", src, "--sensor", sensor, "--records", url)
        assert proc.returncode == 0, proc.stderr  # the job ran; the verdict says no
        assert "verdict         REFUSED" in proc.stdout
        assert "reason" in proc.stdout
    with RecordStore(url) as store:
        assert sorted(r.sensor or "" for r in store.list()) == ["accel", "gyro"]


def test_bad_requests_are_bad_input(six_face: tuple[Path, BoardDistortion], tmp_path: Path) -> None:
    src, _ = six_face
    url = _records(tmp_path)
    proc, _ = run_cli("calibrate", "--input", src, "--sensor", "accel", "--write", "--records", url)
    assert proc.returncode == 2
    assert "--write needs a unit" in proc.stderr
    assert len(proc.stderr.splitlines()) == 1
    proc, _ = run_cli("calibrate", "--input", src, "--sensor", "gyro", "--accel-errors")
    assert proc.returncode == 2 and "--accel-errors needs --sim" in proc.stderr
    proc, _ = run_cli("calibrate", "--hci", "tcp-client:127.0.0.1:9", "--accel-errors")
    assert proc.returncode == 2 and "--accel-errors needs --sim" in proc.stderr
    proc, _ = run_cli("calibrate", "--input", src, "--sensor", "compass", "--records", url)
    assert proc.returncode == 2 and "--sensor" in proc.stderr
    no_gyro = tmp_path / "no-gyro.csv"
    rec = simulate("six-face", rate_hz=50.0, duration_s=12.0, seed=1)
    write_raw_recording(no_gyro, raw_from_sim(rec, gyro=False))
    proc, _ = run_cli("calibrate", "--input", no_gyro, "--sensor", "gyro", "--records", url)
    assert proc.returncode == 2 and "no gyroscope values" in proc.stderr


def test_gyro_live_on_the_emulated_unit(tmp_path: Path) -> None:
    proc, _ = run_cli(
        "calibrate",
        "--sim",
        "--sensor",
        "gyro",
        "--duration",
        "6",
        "--json",
        "--records",
        _records(tmp_path),
        timeout_s=120.0,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    bias_error = np.abs(
        np.array(result["bias_radps"]) - BoardDistortion.for_unit(0).gyro_bias_radps
    )
    print(f"\nlive gyro: {result}, bias error {bias_error.max():.5f} rad/s")
    assert result["verdict"] in ("good", "acceptable")
    # the stream's 1/64 deg/s counts: the bias is found to a fraction of one count
    assert bias_error.max() < np.radians(1 / 64)
