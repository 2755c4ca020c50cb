"""The emulated unit's non-volatile memory: the committed calibrations.

Owns `Nvm`: a tiny key store for what the unit keeps across power cycles, the magnetic and the
inertial calibration committed (together) with `compass_command` COMMIT. Without a path it
lives in memory only. Synchronous, on the unit's thread (the serve process's asyncio loop).

File (`nvm_file_name(serial)` = `unit-SSSSSSSS.nvm`, the serial in 8 upper-case hex digits, in
`serve --nvm-dir`): a small JSON document
`{"format": 3, "serial": N, "calibration": "<96 hex digits or null>", "inertial": "<108 hex
digits or null>", "crc32": "xxxxxxxx"}`, the values being the protocol's own 48-byte
compass_calibration and 54-byte compass_inertial_calibration (each with its CRC-16,
PROTOCOL.md sections 9 and 9a) and `crc32` the zlib CRC-32 of `json.dumps([format, serial,
calibration, inertial])`. Formats 1 (no `crc32`, no `inertial`) and 2 (CRC-32 of `[format,
serial, calibration]`, no `inertial`), written by earlier emulators, are still read; the next
COMMIT rewrites the file as format 3.

- Writes are atomic and durable, as a unit's flash page swap is: a temporary file in the same
  directory, written, flushed and fsync'ed, renamed over the old one, then the directory
  fsync'ed, so a power cut leaves the old file or the new one, never a mixture.
- Loading never kills the unit: a missing file is an empty NVM; a file that cannot be used
  (unreadable, empty, truncated, not JSON, wrong format, bad CRC-32, a calibration the protocol
  refuses) gives an empty NVM too, with `load_error` saying why (one warning in the log). The
  unit then starts uncalibrated and sets status flag bit 5 until a COMMIT succeeds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import tempfile
import zlib
from pathlib import Path

from protocol import Calibration, InertialCalibration, ProtocolError

__all__ = ["NVM_FORMAT_VERSION", "Nvm", "NvmError", "nvm_file_name"]

_log = logging.getLogger(__name__)

NVM_FORMAT_VERSION = 3
_READABLE_FORMATS = (1, 2, 3)
_MAX_FILE_BYTES = 64 * 1024  # a valid file is about 200 bytes


def nvm_file_name(serial: int) -> str:
    """The NVM file name of unit `serial`: `unit-SSSSSSSS.nvm` (8 upper-case hex digits)."""
    return f"unit-{serial:08X}.nvm"


class NvmError(RuntimeError):
    """The NVM file exists but cannot be used (unreadable, wrong format, bad CRC)."""


def _crc32(fmt: object, serial: object, calibration: object, *inertial: object) -> str:
    """Format 2 covers [format, serial, calibration]; format 3 adds the inertial value."""
    body = json.dumps([fmt, serial, calibration, *inertial], separators=(",", ":"))
    return f"{zlib.crc32(body.encode('ascii')):08x}"


class Nvm:
    """Committed calibrations of one unit, in a JSON file (path) or in memory (None)."""

    def __init__(self, path: Path | None = None, *, serial: int = 0) -> None:
        self.path = Path(path) if path is not None else None
        self.serial = serial
        self._calibration: Calibration | None = None
        self._inertial: InertialCalibration | None = None
        self.writes = 0
        self.load_error: str | None = None
        """Why the file found at start-up could not be used (None: it could, or none)."""
        if self.path is not None:
            try:
                self._calibration, self._inertial = self._load(self.path)
            except NvmError as exc:
                self.load_error = str(exc)
                _log.warning("%s; the unit starts uncalibrated", exc)

    def _load(self, path: Path) -> tuple[Calibration | None, InertialCalibration | None]:
        try:
            with path.open("rb") as fh:
                data = fh.read(_MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            return None, None
        except OSError as exc:
            raise NvmError(f"NVM file {path}: cannot be read: {exc.strerror or exc}") from exc
        if not data.strip():
            raise NvmError(f"NVM file {path}: empty")
        if len(data) > _MAX_FILE_BYTES:
            raise NvmError(f"NVM file {path}: larger than {_MAX_FILE_BYTES} bytes")
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise NvmError(f"NVM file {path}: truncated or corrupt ({exc})") from exc
        return self._decode(path, doc)

    def _decode(
        self, path: Path, doc: object
    ) -> tuple[Calibration | None, InertialCalibration | None]:
        if not isinstance(doc, dict) or doc.get("format") not in _READABLE_FORMATS:
            raise NvmError(f"NVM file {path}: not an Oloni NVM file of format 1, 2 or 3")
        fmt, serial, raw = doc.get("format"), doc.get("serial"), doc.get("calibration")
        raw_inertial = doc.get("inertial") if fmt == 3 else None
        covered = (raw_inertial,) if fmt == 3 else ()
        if fmt in (2, 3) and doc.get("crc32") != _crc32(fmt, serial, raw, *covered):
            raise NvmError(f"NVM file {path}: CRC-32 mismatch (corrupt)")
        if serial != self.serial:
            _log.warning(
                "NVM file %s belongs to serial %r, this unit is 0x%X", path, serial, self.serial
            )
        cal = inertial = None
        try:
            if raw is not None:
                cal = Calibration.from_bytes(bytes.fromhex(str(raw)))
        except (ValueError, ProtocolError) as exc:
            raise NvmError(f"NVM file {path}: stored calibration unusable: {exc}") from exc
        try:
            if raw_inertial is not None:
                inertial = InertialCalibration.from_bytes(bytes.fromhex(str(raw_inertial)))
        except (ValueError, ProtocolError) as exc:
            raise NvmError(f"NVM file {path}: stored inertial calibration unusable: {exc}") from exc
        return (
            None if cal is None or cal.model == 0 else cal,
            None if inertial is None or inertial == InertialCalibration.none() else inertial,
        )

    @property
    def calibration(self) -> Calibration | None:
        """The committed calibration, None when nothing (or a model-0 "none") is stored."""
        return self._calibration

    @property
    def inertial(self) -> InertialCalibration | None:
        """The committed inertial calibration, None when neither part is stored."""
        return self._inertial

    def store(
        self, calibration: Calibration | None, inertial: InertialCalibration | None = None
    ) -> None:
        """Commit `calibration` (None or model 0: erase) and `inertial` (None or neither part:
        erase) in one atomic write. OSError if the file cannot be written; the stored
        calibrations (and the file) are then unchanged."""
        cal = None if calibration is None or calibration.model == 0 else calibration
        imu = None if inertial is None or inertial == InertialCalibration.none() else inertial
        if self.path is not None:
            raw = bytes(cal).hex() if cal is not None else None
            raw_imu = bytes(imu).hex() if imu is not None else None
            doc = {
                "format": NVM_FORMAT_VERSION,
                "serial": self.serial,
                "calibration": raw,
                "inertial": raw_imu,
                "crc32": _crc32(NVM_FORMAT_VERSION, self.serial, raw, raw_imu),
            }
            _write_durably(self.path, (json.dumps(doc, indent=2) + "\n").encode("ascii"))
            _log.info(
                "NVM %s: calibration %s, inertial calibration %s",
                self.path,
                "stored" if cal else "erased",
                "stored" if imu else "erased",
            )
        self._calibration = cal  # only once the file holds it
        self._inertial = imu
        self.load_error = None
        self.writes += 1


def _write_durably(path: Path, data: bytes) -> None:
    """Replace `path` by `data` atomically: temporary file in the same directory, fsync,
    rename, fsync of the directory (POSIX; where a directory cannot be opened, e.g. Windows,
    the rename alone)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_directory(path.parent)


def _fsync_directory(directory: Path) -> None:
    try:
        dir_fd = os.open(directory, os.O_RDONLY)
    except OSError:  # not possible on this platform: the rename is still atomic
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
