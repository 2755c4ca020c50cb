"""compass_inertial_calibration: the stored accelerometer and gyroscope calibration, CRC-16.

Owns `InertialCalibration` (values rounded to f32 on construction, the plausibility rules of
PROTOCOL.md section 9a) and `pack_inertial_calibration_fields` (unchecked packing for tests and
tools). Two parts, each with its own validity byte: the accelerometer's ``true = S (raw - b)``
(model 0 none, 7 diagonal S, 10 symmetric S) and the gyroscope's ``true = reading - b`` (0 none,
1 bias). A write replaces both parts; a client that changes one part writes the other back as
the unit holds it (`with_accel` / `with_gyro` on the value read). Pure, stdlib only; any thread.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Self

from protocol._validate import check_finite, check_int, check_length
from protocol.calibration import Matrix3, Vector3
from protocol.crc import crc16_ccitt_false
from protocol.errors import ErrorKind, ProtocolError

__all__ = [
    "ACCEL_BIAS_MAX_MPS2",
    "ACCEL_MODELS",
    "ACCEL_SCALE_DIAG_MAX",
    "ACCEL_SCALE_DIAG_MIN",
    "ACCEL_SCALE_OFFDIAG_MAX",
    "GYRO_BIAS_MAX_RADPS",
    "GYRO_MODELS",
    "INERTIAL_CALIBRATION_LAYOUT_VERSION",
    "INERTIAL_CALIBRATION_LENGTH",
    "InertialCalibration",
    "pack_inertial_calibration_fields",
]

INERTIAL_CALIBRATION_LENGTH = 54
INERTIAL_CALIBRATION_LAYOUT_VERSION = 1
ACCEL_MODELS = (0, 7, 10)
GYRO_MODELS = (0, 1)
#: plausibility bounds (PROTOCOL.md section 9a): well beyond a MEMS part's datasheet limits
ACCEL_BIAS_MAX_MPS2 = 4.903325  # 0.5 g
ACCEL_SCALE_DIAG_MIN = 0.8
ACCEL_SCALE_DIAG_MAX = 1.25
ACCEL_SCALE_OFFDIAG_MAX = 0.1
GYRO_BIAS_MAX_RADPS = 0.5235987755982988  # 30 deg/s

_IDENTITY: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_ZERO: Vector3 = (0.0, 0.0, 0.0)
_STRUCT = struct.Struct("<BBBB3f6f3f")  # 52 bytes, then u16 CRC
_SYM_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # xx yy zz xy xz yz
_SYMMETRY_TOLERANCE = 1e-5
_MODEL_TOLERANCE = 1e-6


def _f32(value: float) -> float:
    packed: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return packed


def _vector(what: str, values: Sequence[float]) -> Vector3:
    if len(values) != 3:
        raise ProtocolError(ErrorKind.RANGE, f"{what} must have 3 values")
    v = [_f32(check_finite(f"{what}[{i}]", x)) for i, x in enumerate(values)]
    return (v[0], v[1], v[2])


def _symmetric(what: str, rows: Sequence[Sequence[float]]) -> Matrix3:
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise ProtocolError(ErrorKind.RANGE, f"{what} must be 3 x 3")
    m = [[check_finite(f"{what}[{i}][{j}]", rows[i][j]) for j in range(3)] for i in range(3)]
    for i, j in ((0, 1), (0, 2), (1, 2)):
        if abs(m[i][j] - m[j][i]) > _SYMMETRY_TOLERANCE * max(1.0, abs(m[i][j])):
            raise ProtocolError(
                ErrorKind.IMPLAUSIBLE,
                f"{what} is not symmetric: [{i}][{j}]={m[i][j]} vs [{j}][{i}]={m[j][i]}",
            )
    return _matrix_from_six([_f32((m[i][j] + m[j][i]) / 2.0) for i, j in _SYM_INDEX])


def _matrix_from_six(six: Sequence[float]) -> Matrix3:
    xx, yy, zz, xy, xz, yz = six
    return ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


@dataclass(frozen=True)
class InertialCalibration:
    """compass_inertial_calibration: accelerometer ``true = S (raw - b)`` (m/s^2) and gyroscope
    ``true = reading - b`` (rad/s).

    accel_model: 0 none, 7 (diagonal S) or 10 (symmetric S); accel_bias_mps2: b;
    accel_scale: S (symmetric); gyro_model: 0 none, 1 bias; gyro_bias_radps: b. Values are
    rounded to f32 on construction; the constructor enforces PROTOCOL.md's plausibility rules
    (a unit refuses a write that breaks them).
    """

    accel_model: int = 0
    accel_bias_mps2: Vector3 = _ZERO
    accel_scale: Matrix3 = _IDENTITY
    gyro_model: int = 0
    gyro_bias_radps: Vector3 = _ZERO
    version: int = field(default=INERTIAL_CALIBRATION_LAYOUT_VERSION)

    def __post_init__(self) -> None:
        if self.version != INERTIAL_CALIBRATION_LAYOUT_VERSION:
            raise ProtocolError(
                ErrorKind.VERSION,
                f"inertial calibration layout version {self.version!r}, "
                f"this protocol knows {INERTIAL_CALIBRATION_LAYOUT_VERSION}",
            )
        accel_model = check_int("accel_model", self.accel_model, 0, 0xFF)
        gyro_model = check_int("gyro_model", self.gyro_model, 0, 0xFF)
        if accel_model not in ACCEL_MODELS:
            raise ProtocolError(
                ErrorKind.RANGE, f"accelerometer model {accel_model} is not one of 0, 7, 10"
            )
        if gyro_model not in GYRO_MODELS:
            raise ProtocolError(ErrorKind.RANGE, f"gyroscope model {gyro_model} is not 0 or 1")
        object.__setattr__(self, "accel_model", accel_model)
        object.__setattr__(self, "gyro_model", gyro_model)
        object.__setattr__(
            self, "accel_bias_mps2", _vector("accel_bias_mps2", self.accel_bias_mps2)
        )
        object.__setattr__(self, "accel_scale", _symmetric("accel_scale", self.accel_scale))
        object.__setattr__(
            self, "gyro_bias_radps", _vector("gyro_bias_radps", self.gyro_bias_radps)
        )
        problem = self._accel_problem() or self._gyro_problem()
        if problem:
            raise ProtocolError(ErrorKind.IMPLAUSIBLE, problem)

    def _accel_problem(self) -> str | None:
        s, b = self.accel_scale, self.accel_bias_mps2
        if self.accel_model == 0:
            if any(b) or s != _IDENTITY:
                return "accelerometer model 0 (none) needs zero bias and the identity scale"
            return None
        if self.accel_model == 7 and any(
            abs(v) > _MODEL_TOLERANCE for v in (s[0][1], s[0][2], s[1][2])
        ):
            return "accelerometer model 7 needs a diagonal scale"
        for i, v in enumerate(b):
            if abs(v) > ACCEL_BIAS_MAX_MPS2:
                return f"accel_bias_mps2[{i}] = {v} beyond +-{ACCEL_BIAS_MAX_MPS2} (0.5 g)"
        for i in range(3):
            if not ACCEL_SCALE_DIAG_MIN <= s[i][i] <= ACCEL_SCALE_DIAG_MAX:
                return (
                    f"accel_scale[{i}][{i}] = {s[i][i]} outside "
                    f"{ACCEL_SCALE_DIAG_MIN}..{ACCEL_SCALE_DIAG_MAX}"
                )
        for v in (s[0][1], s[0][2], s[1][2]):
            if abs(v) >= ACCEL_SCALE_OFFDIAG_MAX:
                return f"accel_scale off-diagonal {v} not below {ACCEL_SCALE_OFFDIAG_MAX}"
        return None  # diagonal in 0.8..1.25 and off-diagonal < 0.1: positive definite

    def _gyro_problem(self) -> str | None:
        b = self.gyro_bias_radps
        if self.gyro_model == 0:
            return "gyroscope model 0 (none) needs a zero bias" if any(b) else None
        for i, v in enumerate(b):
            if abs(v) > GYRO_BIAS_MAX_RADPS:
                return f"gyro_bias_radps[{i}] = {v} beyond +-{GYRO_BIAS_MAX_RADPS:.4f} (30 deg/s)"
        return None

    @classmethod
    def none(cls) -> Self:
        """Neither part stored (what a unit without an inertial calibration reports)."""
        return cls()

    @property
    def has_accel(self) -> bool:
        return self.accel_model != 0

    @property
    def has_gyro(self) -> bool:
        return self.gyro_model != 0

    def with_accel(
        self, bias_mps2: Sequence[float], scale: Sequence[Sequence[float]], *, model: int = 10
    ) -> Self:
        """This value with the accelerometer part replaced (the gyroscope part kept)."""
        try:
            b = tuple(float(v) for v in bias_mps2)
            rows = tuple(tuple(float(v) for v in row) for row in scale)
        except (TypeError, ValueError) as exc:
            raise ProtocolError(ErrorKind.RANGE, f"accelerometer arrays: {exc}") from None
        if len(b) != 3 or len(rows) != 3 or any(len(r) != 3 for r in rows):
            raise ProtocolError(ErrorKind.RANGE, "bias must be (3,), scale (3, 3)")
        return type(self)(
            model,
            (b[0], b[1], b[2]),
            (
                (rows[0][0], rows[0][1], rows[0][2]),
                (rows[1][0], rows[1][1], rows[1][2]),
                (rows[2][0], rows[2][1], rows[2][2]),
            ),
            self.gyro_model,
            self.gyro_bias_radps,
        )

    def with_gyro(self, bias_radps: Sequence[float]) -> Self:
        """This value with the gyroscope bias set (the accelerometer part kept)."""
        try:
            b = tuple(float(v) for v in bias_radps)
        except (TypeError, ValueError) as exc:
            raise ProtocolError(ErrorKind.RANGE, f"gyroscope bias: {exc}") from None
        if len(b) != 3:
            raise ProtocolError(ErrorKind.RANGE, "gyroscope bias must be (3,)")
        return type(self)(
            self.accel_model, self.accel_bias_mps2, self.accel_scale, 1, (b[0], b[1], b[2])
        )

    @property
    def accel_scale_six(self) -> tuple[float, float, float, float, float, float]:
        """S as sent: xx, yy, zz, xy, xz, yz."""
        s = self.accel_scale
        return (s[0][0], s[1][1], s[2][2], s[0][1], s[0][2], s[1][2])

    @classmethod
    def from_bytes(cls, data: bytes) -> Self:
        """Decode 54 bytes; checks length, CRC, version, reserved byte, then plausibility."""
        data = check_length("compass_inertial_calibration", data, INERTIAL_CALIBRATION_LENGTH)
        (crc_sent,) = struct.unpack_from("<H", data, INERTIAL_CALIBRATION_LENGTH - 2)
        crc = crc16_ccitt_false(data[: INERTIAL_CALIBRATION_LENGTH - 2])
        if crc != crc_sent:
            raise ProtocolError(
                ErrorKind.CRC, f"inertial calibration CRC {crc_sent:#06x}, computed {crc:#06x}"
            )
        f = _STRUCT.unpack_from(data)
        version, accel_model, gyro_model, reserved = f[0], f[1], f[2], f[3]
        if version != INERTIAL_CALIBRATION_LAYOUT_VERSION:
            raise ProtocolError(
                ErrorKind.VERSION,
                f"inertial calibration layout version {version}, "
                f"this protocol knows {INERTIAL_CALIBRATION_LAYOUT_VERSION}",
            )
        if reserved != 0:
            raise ProtocolError(ErrorKind.RESERVED, f"reserved byte 3 is {reserved:#04x}, not 0")
        return cls(
            accel_model,
            (f[4], f[5], f[6]),
            _matrix_from_six(f[7:13]),
            gyro_model,
            (f[13], f[14], f[15]),
        )

    def __bytes__(self) -> bytes:
        return pack_inertial_calibration_fields(
            self.version,
            self.accel_model,
            self.gyro_model,
            self.accel_bias_mps2,
            self.accel_scale_six,
            self.gyro_bias_radps,
        )


def pack_inertial_calibration_fields(
    version: int,
    accel_model: int,
    gyro_model: int,
    accel_bias_mps2: Sequence[float],
    accel_scale_six: Sequence[float],
    gyro_bias_radps: Sequence[float],
    reserved: int = 0,
) -> bytes:
    """Pack 54 bytes WITHOUT any plausibility check (CRC appended), for tests and tools that
    need a well-formed but refused value. Raises ProtocolError only if a value does not fit."""
    try:
        body = _STRUCT.pack(
            version,
            accel_model,
            gyro_model,
            reserved,
            *accel_bias_mps2,
            *accel_scale_six,
            *gyro_bias_radps,
        )
    except (struct.error, TypeError, OverflowError) as exc:
        raise ProtocolError(
            ErrorKind.RANGE, f"inertial calibration field does not fit: {exc}"
        ) from None
    return body + struct.pack("<H", crc16_ccitt_false(body))
