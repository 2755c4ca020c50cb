"""Encode and decode every characteristic value of the Oloni compass service (facade).

One frozen dataclass per value, each with `from_bytes(data)` and `__bytes__()`, defined in one
module per characteristic: heading (compass_data), control (compass_ctrl, compass_interval,
compass_command), streams (compass_raw, compass_accel), calibration (compass_calibration) and
status (compass_status). This module re-exports them all. A message object holds exactly what
the wire can carry (constructors quantise to the wire resolution), so
`from_bytes(bytes(m)) == m`; anything the protocol does not allow raises `ProtocolError`.
Pure, stdlib only; any thread or event loop.
"""

from __future__ import annotations

from protocol.calibration import (
    CALIBRATION_LAYOUT_VERSION,
    CALIBRATION_LENGTH,
    CALIBRATION_MODELS,
    FIELD_MAX_UT,
    FIELD_MIN_UT,
    FIT_ERROR_MAX_PCT,
    OFFSET_MAX_UT,
    SOFT_IRON_DIAG_MAX,
    SOFT_IRON_DIAG_MIN,
    SOFT_IRON_OFFDIAG_MAX,
    Calibration,
    Matrix3,
    Vector3,
    pack_calibration_fields,
)
from protocol.control import (
    TILT_MODE_NAMES,
    AccelMode,
    Command,
    Ctrl,
    Interval,
    Refresh,
    TiltMode,
)
from protocol.heading import (
    HEADING_COUNTS_PER_TURN,
    HEADING_PACKET_LENGTH,
    HeadingPacket,
)
from protocol.inertial_calibration import (
    INERTIAL_CALIBRATION_LAYOUT_VERSION,
    INERTIAL_CALIBRATION_LENGTH,
    InertialCalibration,
    pack_inertial_calibration_fields,
)
from protocol.status import (
    STATUS_LENGTH,
    STATUS_NOT_AVAILABLE,
    CalibrationState,
    Status,
    StatusFlags,
)
from protocol.streams import (
    ACCEL_ANGLE_MAX_COUNTS,
    ACCEL_HEADER_LENGTH,
    ACCEL_RECORD_LENGTH,
    BATCH_MAX_HOLD_S,
    RAW_HEADER_LENGTH,
    RAW_RECORD_LENGTH,
    AccelFrame,
    RawFrame,
    RawRecord,
    accel_batch_records,
    accel_records_per_notification,
    raw_batch_records,
    raw_records_per_notification,
)

__all__ = [
    "ACCEL_ANGLE_MAX_COUNTS",
    "ACCEL_HEADER_LENGTH",
    "ACCEL_RECORD_LENGTH",
    "BATCH_MAX_HOLD_S",
    "CALIBRATION_LAYOUT_VERSION",
    "CALIBRATION_LENGTH",
    "CALIBRATION_MODELS",
    "FIELD_MAX_UT",
    "FIELD_MIN_UT",
    "FIT_ERROR_MAX_PCT",
    "HEADING_COUNTS_PER_TURN",
    "HEADING_PACKET_LENGTH",
    "INERTIAL_CALIBRATION_LAYOUT_VERSION",
    "INERTIAL_CALIBRATION_LENGTH",
    "OFFSET_MAX_UT",
    "RAW_HEADER_LENGTH",
    "RAW_RECORD_LENGTH",
    "SOFT_IRON_DIAG_MAX",
    "SOFT_IRON_DIAG_MIN",
    "SOFT_IRON_OFFDIAG_MAX",
    "STATUS_LENGTH",
    "STATUS_NOT_AVAILABLE",
    "TILT_MODE_NAMES",
    "AccelFrame",
    "AccelMode",
    "Calibration",
    "CalibrationState",
    "Command",
    "Ctrl",
    "HeadingPacket",
    "InertialCalibration",
    "Interval",
    "Matrix3",
    "RawFrame",
    "RawRecord",
    "Refresh",
    "Status",
    "StatusFlags",
    "TiltMode",
    "Vector3",
    "accel_batch_records",
    "accel_records_per_notification",
    "pack_calibration_fields",
    "pack_inertial_calibration_fields",
    "raw_batch_records",
    "raw_records_per_notification",
]
