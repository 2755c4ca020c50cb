"""The Oloni compass GATT service: UUIDs, characteristics, ATT error codes, stream constants.

The single source of truth for every UUID and characteristic property (PROTOCOL.md documents
them in prose). Pure data, stdlib only; importable from any thread or event loop.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "ATT_INVALID_LENGTH",
    "ATT_MTU_DEFAULT",
    "ATT_MTU_MAX",
    "ATT_NOTIFY_OVERHEAD",
    "ATT_OUT_OF_RANGE",
    "ATT_VALUE_REJECTED",
    "CHARACTERISTICS",
    "COMPASS_ACCEL",
    "COMPASS_CALIBRATION",
    "COMPASS_COMMAND",
    "COMPASS_CTRL",
    "COMPASS_DATA",
    "COMPASS_INERTIAL_CALIBRATION",
    "COMPASS_INTERVAL",
    "COMPASS_RAW",
    "COMPASS_REFRESH",
    "COMPASS_STATUS",
    "HEADINGS_PER_PACKET",
    "HEADING_INVALID",
    "PROTOCOL_VERSION",
    "RATE_MAX_HZ",
    "RATE_MIN_HZ",
    "REFRESH_DEFAULT_HZ",
    "REFRESH_MAX_HZ",
    "SERVICE_UUID",
    "Characteristic",
    "Property",
    "characteristic_by_uuid",
]

PROTOCOL_VERSION = 1

SERVICE_UUID = "378509f7-90ab-4a32-912a-3b137fde0f6e"

# ATT error codes the unit answers a refused write with.
ATT_INVALID_LENGTH = 0x0D  # Invalid Attribute Value Length (Core spec)
ATT_VALUE_REJECTED = 0x80  # first application error code: value not accepted
ATT_OUT_OF_RANGE = 0xFF  # Out of Range (Core Specification Supplement, common profile errors)

ATT_MTU_DEFAULT = 23  # every link starts here; a notification carries ATT_MTU - 3 bytes
ATT_MTU_MAX = 517
ATT_NOTIFY_OVERHEAD = 3  # opcode + handle

RATE_MIN_HZ = 1
RATE_MAX_HZ = 200
#: compass_refresh: the buffer refresh rate while the stream is off (0 = off).
REFRESH_MAX_HZ = 10
REFRESH_DEFAULT_HZ = 5
HEADINGS_PER_PACKET = 8
HEADING_INVALID = 0xFFF


class Property(enum.Flag):
    """GATT characteristic properties used by the service."""

    READ = enum.auto()
    WRITE = enum.auto()
    WRITE_WITHOUT_RESPONSE = enum.auto()
    NOTIFY = enum.auto()


_PROPERTY_NAMES = {
    Property.READ: "read",
    Property.WRITE: "write",
    Property.WRITE_WITHOUT_RESPONSE: "write-without-response",
    Property.NOTIFY: "notify",
}


@dataclass(frozen=True)
class Characteristic:
    """One characteristic of the compass service.

    `length` is the fixed value length in bytes, or None for the variable-length streams
    (`min_length` and `record_length` then describe them: length = min_length + k*record_length).
    """

    name: str
    uuid: str
    properties: Property
    length: int | None
    min_length: int
    record_length: int = 0

    @property
    def property_names(self) -> tuple[str, ...]:
        """The properties as bleak spells them ("read", "write-without-response", ...)."""
        return tuple(name for flag, name in _PROPERTY_NAMES.items() if flag in self.properties)


_RW = Property.READ | Property.WRITE | Property.WRITE_WITHOUT_RESPONSE

COMPASS_DATA = Characteristic(
    "compass_data", "6b4a50d1-d3f5-45e9-9538-900375bcc9cd", Property.READ | Property.NOTIFY, 16, 16
)
COMPASS_CTRL = Characteristic("compass_ctrl", "f66dad14-178e-4564-90a1-8faa5d0fecda", _RW, 1, 1)
COMPASS_INTERVAL = Characteristic(
    "compass_interval", "da7c4179-6bfe-4187-a464-9f6d2ae0b756", _RW, 1, 1
)
COMPASS_RAW = Characteristic(
    "compass_raw", "c346acbb-d9e8-4d10-96d0-00413cca0b3a", Property.NOTIFY, None, 20, 18
)
COMPASS_ACCEL = Characteristic(
    "compass_accel", "81c6202f-bc56-449b-a5b5-fbfde7545b55", Property.NOTIFY, None, 10, 6
)
COMPASS_CALIBRATION = Characteristic(
    "compass_calibration",
    "a31e56ff-cf0b-47da-9fbb-350515e3fe19",
    Property.READ | Property.WRITE,
    48,
    48,
)
#: the accelerometer and gyroscope calibration (added within protocol version 1, section 9a)
COMPASS_INERTIAL_CALIBRATION = Characteristic(
    "compass_inertial_calibration",
    "a4304100-d32b-4106-a889-69fcd3026dd6",
    Property.READ | Property.WRITE,
    54,
    54,
)
COMPASS_STATUS = Characteristic(
    "compass_status", "f3a605da-c941-4c8e-9a08-a7f23df1ee33", Property.READ, 28, 28
)
COMPASS_COMMAND = Characteristic(
    "compass_command", "f1ee2dca-3da2-40c3-86c4-3986e0e2702b", Property.WRITE, 1, 1
)
COMPASS_REFRESH = Characteristic(
    "compass_refresh", "a9064b42-c3da-4fce-b994-34fe052d2d95", Property.READ | Property.WRITE, 1, 1
)

CHARACTERISTICS: tuple[Characteristic, ...] = (
    COMPASS_DATA,
    COMPASS_CTRL,
    COMPASS_INTERVAL,
    COMPASS_RAW,
    COMPASS_ACCEL,
    COMPASS_CALIBRATION,
    COMPASS_STATUS,
    COMPASS_COMMAND,
    COMPASS_REFRESH,
    COMPASS_INERTIAL_CALIBRATION,
)

_BY_UUID = {c.uuid: c for c in CHARACTERISTICS}


def characteristic_by_uuid(uuid: str) -> Characteristic:
    """Look a characteristic up by UUID (any case); KeyError if it is not in the service."""
    return _BY_UUID[uuid.lower()]
