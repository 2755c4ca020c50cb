"""The stored accelerometer and gyroscope calibration on the emulated unit and in the firmware:
compass_inertial_calibration's write, read back, refusals, commit, revert and reboot, and the
C module applying it before tilt and fusion."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.device.heading_accuracy import accel_tilt_error_deg
from firmware_sim.device.native import FirmwareCompass, FirmwareError
from firmware_sim.device.unit import EmulatedUnit, UnitWriteError
from firmware_sim.world.board import BoardDistortion
from firmware_sim.world.physics import simulate
from protocol import (
    COMPASS_CALIBRATION,
    COMPASS_COMMAND,
    COMPASS_INERTIAL_CALIBRATION,
    Calibration,
    Command,
    InertialCalibration,
    StatusFlags,
    pack_inertial_calibration_fields,
)

IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
ACCEL = InertialCalibration.none().with_accel(
    (0.12, -0.08, 0.05), ((1.01, 0.003, -0.002), (0.003, 0.99, 0.004), (-0.002, 0.004, 1.005))
)
GYRO_BIAS = (0.004, -0.003, 0.002)


def _pending(unit: EmulatedUnit) -> bool:
    return bool(unit.status().flags & StatusFlags.CALIBRATION_UNCOMMITTED)


def _read(unit: EmulatedUnit) -> InertialCalibration:
    return InertialCalibration.from_bytes(unit.read(COMPASS_INERTIAL_CALIBRATION))


def test_write_read_back_commit_and_reboot(tmp_path: Path) -> None:
    path = tmp_path / "unit.nvm"
    unit = EmulatedUnit(nvm_path=path)
    assert _read(unit) == InertialCalibration.none()
    unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(ACCEL))
    assert unit.read(COMPASS_INERTIAL_CALIBRATION) == bytes(ACCEL)
    assert _pending(unit)
    unit.write(COMPASS_COMMAND, bytes(Command.COMMIT))
    assert not _pending(unit)
    doc = json.loads(path.read_text())
    assert doc["format"] == 3 and doc["inertial"] == bytes(ACCEL).hex()
    assert doc["calibration"] is None  # no magnetic calibration was committed
    rebooted = EmulatedUnit(nvm_path=path)
    assert _read(rebooted) == ACCEL
    assert not _pending(rebooted)


def test_a_write_that_is_not_plausible_is_refused_and_changes_nothing() -> None:
    unit = EmulatedUnit()
    unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(ACCEL))
    six = list(ACCEL.accel_scale_six)
    bad = {
        "scale 1.5": pack_inertial_calibration_fields(
            1, 10, 0, (0, 0, 0), [1.5, *six[1:]], (0,) * 3
        ),
        "gyro 1 rad/s": pack_inertial_calibration_fields(
            1, 0, 1, (0,) * 3, (1, 1, 1, 0, 0, 0), (1, 0, 0)
        ),
        "reserved": pack_inertial_calibration_fields(
            1, 0, 0, (0,) * 3, (1, 1, 1, 0, 0, 0), (0,) * 3, 7
        ),
    }
    for what, data in bad.items():
        with pytest.raises(UnitWriteError) as info:
            unit.write(COMPASS_INERTIAL_CALIBRATION, data)
        assert info.value.att_code == 0x80, what
    with pytest.raises(UnitWriteError) as info:
        unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(ACCEL)[:53])
    assert info.value.att_code == 0x0D
    assert _read(unit) == ACCEL


def test_discard_and_a_lost_central_revert_both_calibrations(tmp_path: Path) -> None:
    unit = EmulatedUnit(nvm_path=tmp_path / "unit.nvm")
    unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(ACCEL))
    unit.write(COMPASS_COMMAND, bytes(Command.COMMIT))
    both = ACCEL.with_gyro(GYRO_BIAS)
    unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(both))
    unit.write(COMPASS_COMMAND, bytes(Command.DISCARD))
    assert _read(unit) == ACCEL and not _pending(unit)
    unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(both))
    unit.central_disconnected()
    assert _read(unit) == ACCEL and not _pending(unit)


def test_magnetic_and_inertial_calibrations_do_not_touch_each_other(tmp_path: Path) -> None:
    unit = EmulatedUnit(nvm_path=tmp_path / "unit.nvm")
    mag = Calibration.from_arrays(4, (10.0, -5.0, 3.0), IDENTITY, 50.0, 1.0)
    unit.write(COMPASS_INERTIAL_CALIBRATION, bytes(ACCEL))
    unit.write(COMPASS_CALIBRATION, bytes(mag))
    unit.write(COMPASS_COMMAND, bytes(Command.COMMIT))
    assert _read(unit) == ACCEL
    unit.write(COMPASS_COMMAND, bytes(Command.CLEAR))  # the magnetic one only
    assert unit.calibration.model == 0 and _read(unit) == ACCEL
    unit.write(COMPASS_COMMAND, bytes(Command.COMMIT))
    rebooted = EmulatedUnit(nvm_path=tmp_path / "unit.nvm")
    assert rebooted.calibration.model == 0 and _read(rebooted) == ACCEL


def test_the_firmware_corrects_the_accelerometer_before_tilt() -> None:
    board = BoardDistortion.for_unit(0).with_accel_errors(0)
    before = accel_tilt_error_deg(board, seed=0)
    after = accel_tilt_error_deg(board, board.accel_bias_mps2, board.accel_scale, seed=0)
    print(f"\ntilt error on the turntable: {before:.3f} deg raw, {after:.3f} deg corrected")
    assert before > 0.5
    assert after < 0.1


@pytest.mark.parametrize("tilt", ["gyro", "fused"])
def test_the_firmware_takes_the_gyroscope_bias_off(tilt: str) -> None:
    bias = np.radians([3.0, -2.0, 2.5])
    board = dataclasses.replace(BoardDistortion.for_unit(0), gyro_bias_radps=bias)
    rec = simulate("turntable", rate_hz=50.0, duration_s=40.0, seed=0, board=board, noise_ut=0.35)
    counts = rec.counts()
    errors = []
    for corrected in (False, True):
        compass = FirmwareCompass(rate_hz=50, filter_on=False, tilt=tilt)
        if corrected:
            compass.set_inertial_calibration(None, None, bias)
        out = compass.update_batch(counts.mag, counts.accel, counts.gyro)
        roll = np.abs(out.roll_deg - rec.truth.roll_deg)
        pitch = np.abs(out.pitch_deg - rec.truth.pitch_deg)
        errors.append(float(np.median(np.maximum(roll, pitch))))
    print(f"\n{tilt} tilt error, 3 deg/s gyro bias: {errors[0]:.3f} raw, {errors[1]:.3f} corrected")
    assert errors[0] > 1.0
    assert errors[1] < 0.2


def test_the_firmware_refuses_what_it_cannot_apply() -> None:
    compass = FirmwareCompass(rate_hz=50)
    with pytest.raises(FirmwareError, match="go together"):
        compass.set_inertial_calibration((0.0, 0.0, 0.0), None)
    with pytest.raises(FirmwareError, match="not finite, out of range or singular"):
        compass.set_inertial_calibration((0.0, 0.0, 0.0), np.zeros((3, 3)))
    with pytest.raises(FirmwareError, match="finite"):
        compass.set_inertial_calibration(None, None, (float("nan"), 0.0, 0.0))
    compass.set_inertial_calibration()  # none: accepted
