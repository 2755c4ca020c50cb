"""compass_status: the unit's 28-byte status and info value.

Owns `Status`, `StatusFlags` and `CalibrationState`. Pure, stdlib only; any thread.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Self

from protocol._validate import (
    U16_MAX,
    U32_MAX,
    check_finite,
    check_int,
    check_length,
    int_tuple,
)
from protocol.control import Ctrl
from protocol.errors import ErrorKind, ProtocolError
from protocol.gatt import (
    PROTOCOL_VERSION,
    RATE_MAX_HZ,
    RATE_MIN_HZ,
)
from protocol.scales import (
    FIELD_UT_PER_COUNT,
    FIT_ERROR_PCT_PER_COUNT,
)

__all__ = [
    "STATUS_LENGTH",
    "STATUS_NOT_AVAILABLE",
    "CalibrationState",
    "Status",
    "StatusFlags",
]

STATUS_LENGTH = 28
STATUS_NOT_AVAILABLE = 0xFFFF  # fit error / field magnitude: no value
_FIT_COUNTS_PER_PCT = round(1 / FIT_ERROR_PCT_PER_COUNT)
_FIELD_COUNTS_PER_UT = round(1 / FIELD_UT_PER_COUNT)


class CalibrationState(enum.IntEnum):
    """Which corrections the unit applies (status byte 10)."""

    NONE = 0
    RUNTIME = 1  # runtime hard-iron fit only
    STORED = 2  # stored calibration only
    STORED_AND_RUNTIME = 3


class StatusFlags(enum.IntFlag):
    """compass_status flags (bits 6-15 reserved, 0)."""

    SATURATION = 0x0001  # a saturated magnetometer or accelerometer sample since start
    INTERFERENCE = 0x0002  # field magnitude or dip far from the calibrated field
    BUFFER_FILLING = 0x0004  # no fit yet: too few buffer cells, or not turned over every way
    CALIBRATION_IN_NVM = 0x0008  # a calibration is stored in non-volatile memory
    CALIBRATION_UNCOMMITTED = 0x0010  # a written calibration is not yet committed
    NVM_ERROR = 0x0020  # NVM unreadable at start-up: started uncalibrated, until a COMMIT


_STATUS_FLAGS_ALL = 0x003F
_STATUS_STRUCT = struct.Struct("<B3BIBBBBHHHHII")


def _fixed_to_u16(what: str, value: float | None, counts_per_unit: int) -> int:
    if value is None:
        return STATUS_NOT_AVAILABLE
    v = check_finite(what, value)
    if v < 0.0:
        raise ProtocolError(ErrorKind.RANGE, f"{what} = {v} is negative")
    return min(round(v * counts_per_unit), STATUS_NOT_AVAILABLE - 1)


def _u16_to_fixed(counts: int, counts_per_unit: int) -> float | None:
    return None if counts == STATUS_NOT_AVAILABLE else counts / counts_per_unit


@dataclass(frozen=True)
class Status:
    """compass_status: what the unit is doing (28 bytes, read).

    fit_error_pct and field_ut are quantised to 0.01 and saturate at 655.34; None means no value
    (wire 0xFFFF). `fit_status` is the firmware's fit status code (compass_fit_status_t).
    """

    protocol_version: int
    firmware_version: tuple[int, int, int]
    serial: int
    rate_hz: int
    ctrl: Ctrl
    calibration_state: CalibrationState
    fit_status: int
    fit_error_pct: float | None
    field_ut: float | None
    flags: StatusFlags
    buffer_count: int
    samples_produced: int
    samples_dropped: int

    def __post_init__(self) -> None:
        if self.protocol_version != PROTOCOL_VERSION:
            raise ProtocolError(
                ErrorKind.VERSION,
                f"protocol version {self.protocol_version!r}, this client knows {PROTOCOL_VERSION}",
            )
        object.__setattr__(
            self,
            "firmware_version",
            int_tuple("firmware_version", self.firmware_version, 3, 0, 0xFF),
        )
        object.__setattr__(self, "serial", check_int("serial", self.serial, 0, U32_MAX))
        object.__setattr__(
            self, "rate_hz", check_int("rate_hz", self.rate_hz, RATE_MIN_HZ, RATE_MAX_HZ)
        )
        if not isinstance(self.ctrl, Ctrl):
            raise ProtocolError(ErrorKind.RANGE, f"ctrl must be a Ctrl, got {self.ctrl!r}")
        try:
            object.__setattr__(self, "calibration_state", CalibrationState(self.calibration_state))
        except ValueError:
            raise ProtocolError(
                ErrorKind.RANGE, f"calibration state {self.calibration_state!r} not 0..3"
            ) from None
        object.__setattr__(self, "fit_status", check_int("fit_status", self.fit_status, 0, 0xFF))
        fit_counts = _fixed_to_u16("fit_error_pct", self.fit_error_pct, _FIT_COUNTS_PER_PCT)
        field_counts = _fixed_to_u16("field_ut", self.field_ut, _FIELD_COUNTS_PER_UT)
        object.__setattr__(self, "fit_error_pct", _u16_to_fixed(fit_counts, _FIT_COUNTS_PER_PCT))
        object.__setattr__(self, "field_ut", _u16_to_fixed(field_counts, _FIELD_COUNTS_PER_UT))
        flags = check_int("flags", int(self.flags), 0, U16_MAX)
        if flags & ~_STATUS_FLAGS_ALL:
            raise ProtocolError(
                ErrorKind.RESERVED, f"status flags {flags:#06x} set reserved bits 6-15"
            )
        object.__setattr__(self, "flags", StatusFlags(flags))
        object.__setattr__(
            self, "buffer_count", check_int("buffer_count", self.buffer_count, 0, U16_MAX)
        )
        object.__setattr__(
            self,
            "samples_produced",
            check_int("samples_produced", self.samples_produced, 0, U32_MAX),
        )
        object.__setattr__(
            self, "samples_dropped", check_int("samples_dropped", self.samples_dropped, 0, U32_MAX)
        )

    @property
    def firmware_text(self) -> str:
        """The firmware version as people and files write it: "1.0.0"."""
        return ".".join(str(v) for v in self.firmware_version)

    @classmethod
    def from_bytes(cls, data: bytes) -> Self:
        data = check_length("compass_status", data, STATUS_LENGTH)
        f = _STATUS_STRUCT.unpack(data)
        if f[0] != PROTOCOL_VERSION:
            raise ProtocolError(
                ErrorKind.VERSION, f"protocol version {f[0]}, this client knows {PROTOCOL_VERSION}"
            )
        if not RATE_MIN_HZ <= f[5] <= RATE_MAX_HZ:
            raise ProtocolError(ErrorKind.RANGE, f"status rate {f[5]} Hz outside 1..200")
        return cls(
            protocol_version=f[0],
            firmware_version=(f[1], f[2], f[3]),
            serial=f[4],
            rate_hz=f[5],
            ctrl=Ctrl.from_value(f[6]),
            calibration_state=f[7],
            fit_status=f[8],
            fit_error_pct=_u16_to_fixed(f[9], _FIT_COUNTS_PER_PCT),
            field_ut=_u16_to_fixed(f[10], _FIELD_COUNTS_PER_UT),
            flags=StatusFlags(f[11]) if not f[11] & ~_STATUS_FLAGS_ALL else _bad_flags(f[11]),
            buffer_count=f[12],
            samples_produced=f[13],
            samples_dropped=f[14],
        )

    def __bytes__(self) -> bytes:
        return _STATUS_STRUCT.pack(
            self.protocol_version,
            *self.firmware_version,
            self.serial,
            self.rate_hz,
            self.ctrl.value,
            int(self.calibration_state),
            self.fit_status,
            _fixed_to_u16("fit_error_pct", self.fit_error_pct, _FIT_COUNTS_PER_PCT),
            _fixed_to_u16("field_ut", self.field_ut, _FIELD_COUNTS_PER_UT),
            int(self.flags),
            self.buffer_count,
            self.samples_produced,
            self.samples_dropped,
        )


def _bad_flags(flags: int) -> StatusFlags:
    raise ProtocolError(ErrorKind.RESERVED, f"status flags {flags:#06x} set reserved bits 6-15")
