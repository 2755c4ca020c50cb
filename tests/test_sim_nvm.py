"""The emulated unit's NVM (firmware_sim/device/nvm.py): durable atomic writes, CRC-checked loads,
and
a file that cannot be used gives an uncalibrated unit with status flag bit 5 (NVM error) and one
log line, never a dead unit or a dead `serve` (PROTOCOL.md section 10)."""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_sim.device import nvm as nvm_module
from firmware_sim.device.nvm import NVM_FORMAT_VERSION, Nvm, nvm_file_name
from firmware_sim.device.unit import EmulatedUnit
from protocol.control import Command
from protocol.gatt import COMPASS_CALIBRATION, COMPASS_COMMAND
from protocol.messages import Calibration, StatusFlags

SERIAL = 0x0A11
CAL = Calibration(
    model=4,
    offset_ut=(12.5, -30.25, 101.0),
    soft_iron_inverse=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    field_ut=52.7,
    fit_error_pct=1.5,
)


def test_file_name_is_the_serial_in_8_hex_digits() -> None:
    assert nvm_file_name(0x0A11) == "unit-00000A11.nvm"
    assert nvm_file_name(0xDEADBEEF) == "unit-DEADBEEF.nvm"


def test_the_studio_uses_the_same_name() -> None:
    from compass_studio.device.link import sim_nvm_path

    assert sim_nvm_path(Path("d"), 0x0A12) == Path("d") / nvm_file_name(0x0A12)


def _committed_file(tmp_path: Path) -> Path:
    path = tmp_path / nvm_file_name(SERIAL)
    Nvm(path, serial=SERIAL).store(CAL)
    return path


def test_store_and_load_round_trip_with_crc(tmp_path: Path) -> None:
    path = _committed_file(tmp_path)
    doc = json.loads(path.read_text())
    assert doc["format"] == NVM_FORMAT_VERSION == 3
    assert re.fullmatch(r"[0-9a-f]{8}", doc["crc32"])
    again = Nvm(path, serial=SERIAL)
    assert again.calibration == CAL and again.load_error is None
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


def test_store_is_fsynced_then_renamed_then_the_directory_fsynced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync-dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "fsync-file")
        real_fsync(fd)

    def replace(src: str, dst: str) -> None:
        assert Path(src).parent == Path(dst).parent  # the temporary file is in the same dir
        events.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(nvm_module.os, "fsync", fsync)
    monkeypatch.setattr(nvm_module.os, "replace", replace)
    Nvm(tmp_path / nvm_file_name(SERIAL), serial=SERIAL).store(CAL)
    if sys.platform.startswith("linux"):
        assert events == ["fsync-file", "rename", "fsync-dir"]
    else:
        assert events[:2] == ["fsync-file", "rename"]


def test_a_failed_write_keeps_the_old_file_and_value(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _committed_file(tmp_path)
    before = path.read_bytes()
    store = Nvm(path, serial=SERIAL)

    def fail(_fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(nvm_module.os, "fsync", fail)
    with pytest.raises(OSError):
        store.store(None)
    assert path.read_bytes() == before and store.calibration == CAL
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "empty":
        path.write_bytes(b"")
    elif how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "bit flip in the calibration":
        doc = json.loads(data)
        raw = bytearray.fromhex(doc["calibration"])
        raw[5] ^= 0x01
        doc["calibration"] = raw.hex()
        path.write_text(json.dumps(doc))
    elif how == "bit flip in the serial":
        doc = json.loads(data)
        doc["serial"] ^= 0x100
        path.write_text(json.dumps(doc))
    elif how == "binary garbage":
        path.write_bytes(bytes(range(256)))
    elif how == "a directory":
        path.unlink()
        path.mkdir()
    elif how == "wrong format":
        path.write_text(json.dumps({"format": 99}))
    else:
        raise AssertionError(how)


DAMAGE = [
    "empty",
    "truncated",
    "bit flip in the calibration",
    "bit flip in the serial",
    "binary garbage",
    "a directory",
    "wrong format",
]


@pytest.mark.parametrize("how", DAMAGE)
def test_an_unusable_file_gives_an_uncalibrated_unit_with_the_flag(
    tmp_path: Path, how: str, caplog: pytest.LogCaptureFixture
) -> None:
    path = _committed_file(tmp_path)
    _damage(path, how)
    with caplog.at_level(logging.INFO, logger="firmware_sim"):
        unit = EmulatedUnit(serial=SERIAL, nvm_path=path)
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    assert str(path) in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()
    assert unit.calibration == Calibration.none()
    flags = unit.status().flags
    assert StatusFlags.NVM_ERROR in flags
    assert StatusFlags.CALIBRATION_IN_NVM not in flags
    if how == "a directory":
        return
    # A COMMIT rewrites the NVM and clears the flag; the next power-on reads it back.
    unit.write(COMPASS_CALIBRATION, bytes(CAL))
    unit.write(COMPASS_COMMAND, bytes(Command.COMMIT))
    assert StatusFlags.NVM_ERROR not in unit.status().flags
    assert EmulatedUnit(serial=SERIAL, nvm_path=path).calibration == CAL


def test_an_unreadable_file_gives_an_uncalibrated_unit(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        pytest.skip("root reads a file whatever its mode")
    path = _committed_file(tmp_path)
    path.chmod(0)
    unit = EmulatedUnit(serial=SERIAL, nvm_path=path)
    assert StatusFlags.NVM_ERROR in unit.status().flags
    assert unit.calibration == Calibration.none()


def test_format_1_files_of_earlier_emulators_are_read_and_migrated(tmp_path: Path) -> None:
    path = tmp_path / nvm_file_name(SERIAL)
    path.write_text(json.dumps({"format": 1, "serial": SERIAL, "calibration": bytes(CAL).hex()}))
    unit = EmulatedUnit(serial=SERIAL, nvm_path=path)
    assert unit.calibration == CAL
    assert StatusFlags.NVM_ERROR not in unit.status().flags
    unit.write(COMPASS_COMMAND, bytes(Command.COMMIT))  # nothing uncommitted: rewrite anyway
    assert json.loads(path.read_text())["format"] == 3
    assert EmulatedUnit(serial=SERIAL, nvm_path=path).calibration == CAL


@pytest.mark.parametrize("how", ["empty", "truncated", "bit flip in the calibration"])
def test_serve_comes_up_with_a_corrupt_nvm_file(tmp_path: Path, how: str) -> None:
    path = _committed_file(tmp_path)
    _damage(path, how)
    command = [sys.executable, "-m", "firmware_sim", "serve", "--hci", "tcp-server:127.0.0.1:0",
               "--nvm-dir", str(tmp_path), "--exit-with-stdin"]  # fmt: skip
    pipes = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    with subprocess.Popen(command, text=True, **pipes) as proc:  # type: ignore[call-overload]
        try:
            line = proc.stdout.readline()
            assert line.startswith("listening on tcp-server:127.0.0.1:"), line
            proc.stdin.close()
            assert proc.wait(timeout=30) == 0
            err = proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
    nvm_lines = [ln for ln in err.splitlines() if "NVM file" in ln]
    assert len(nvm_lines) == 1 and "uncalibrated" in nvm_lines[0], err
    assert "Traceback" not in err
