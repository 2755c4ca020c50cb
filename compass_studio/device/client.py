"""The client side of the compass service: every read, write and subscription of its
characteristics (Bumble's service/proxy pairing; the server side is `firmware_sim.radio`).

Owns `CompassClient`, which wraps one connected `bleak.BleakClient` (or anything with the same
GATT methods: tests pass fakes) and speaks `protocol`'s typed messages: `read_status`,
`read_calibration`, `write_calibration`, `read_inertial_calibration`,
`write_inertial_calibration`, `send_command`, `write_interval`, `write_ctrl`, `read_refresh` /
`write_refresh`,
`subscribe` / `unsubscribe` of the three notification streams. It is the only studio module that
names a compass characteristic or calls `read_gatt_char` / `write_gatt_char` / `start_notify` /
`stop_notify` (`tests/test_architecture.py` checks). It decodes nothing it is not asked for and
keeps no state but the set of streams it subscribed; errors of the BLE stack (BleakError,
TimeoutError, OSError) and protocol's `ProtocolError` for an undecodable answer reach the caller.
Runs on the program's one asyncio loop.
"""

from __future__ import annotations

import contextlib
import enum
from collections.abc import Callable
from typing import Any, Protocol

from bleak.exc import BleakError

from protocol.gatt import (
    COMPASS_ACCEL,
    COMPASS_CALIBRATION,
    COMPASS_COMMAND,
    COMPASS_CTRL,
    COMPASS_DATA,
    COMPASS_INERTIAL_CALIBRATION,
    COMPASS_INTERVAL,
    COMPASS_RAW,
    COMPASS_REFRESH,
    COMPASS_STATUS,
)
from protocol.messages import (
    Calibration,
    Command,
    Ctrl,
    InertialCalibration,
    Interval,
    Refresh,
    Status,
)

#: A notification's payload, as the stream's callback receives it.
PayloadCallback = Callable[[bytearray], None]


class GattClient(Protocol):
    """The part of `bleak.BleakClient` the compass client uses (fakes in tests implement it)."""

    async def read_gatt_char(self, char_specifier: str, /) -> bytearray: ...

    async def write_gatt_char(
        self, char_specifier: str, data: bytes, /, response: bool | None = ...
    ) -> None: ...


class Stream(enum.Enum):
    """The compass service's notification streams (value: the characteristic's UUID)."""

    HEADINGS = COMPASS_DATA.uuid
    RAW = COMPASS_RAW.uuid
    ACCEL = COMPASS_ACCEL.uuid


class CompassClient:
    """All client access to the compass service of one connected unit (see module docstring)."""

    def __init__(self, gatt: GattClient) -> None:
        self._gatt = gatt
        self._subscribed: set[Stream] = set()

    @classmethod
    def of(cls, client: CompassClient | GattClient) -> CompassClient:
        """`client` itself, or a compass client wrapping a bare GATT client."""
        return client if isinstance(client, CompassClient) else cls(client)

    @property
    def is_connected(self) -> bool:
        """The GATT client's own answer; True when it cannot tell (a fake without one)."""
        return bool(getattr(self._gatt, "is_connected", True))

    @property
    def mtu_size(self) -> int | None:
        """The ATT MTU when the GATT client knows it, else None."""
        mtu = getattr(self._gatt, "mtu_size", None)
        return mtu if isinstance(mtu, int) and not isinstance(mtu, bool) else None

    # ---------------------------------------------------------------- reads

    async def read_status(self) -> Status:
        """compass_status, decoded (ProtocolError if it cannot be)."""
        return Status.from_bytes(bytes(await self._gatt.read_gatt_char(COMPASS_STATUS.uuid)))

    async def read_calibration(self) -> Calibration:
        """compass_calibration, decoded (ProtocolError if it cannot be; model 0: none)."""
        data = await self._gatt.read_gatt_char(COMPASS_CALIBRATION.uuid)
        return Calibration.from_bytes(bytes(data))

    async def read_inertial_calibration(self) -> InertialCalibration:
        """compass_inertial_calibration, decoded (ProtocolError if it cannot be; a unit whose
        firmware lacks it: the GATT client's error for an unknown characteristic)."""
        data = await self._gatt.read_gatt_char(COMPASS_INERTIAL_CALIBRATION.uuid)
        return InertialCalibration.from_bytes(bytes(data))

    async def read_refresh(self) -> Refresh:
        """compass_refresh: the unit's calibration-buffer refresh while its stream is off."""
        return Refresh.from_bytes(bytes(await self._gatt.read_gatt_char(COMPASS_REFRESH.uuid)))

    # ---------------------------------------------------------------- writes (with response)

    async def write_calibration(self, payload: Calibration | bytes) -> None:
        """Write compass_calibration (a Calibration, or its 48 encoded bytes)."""
        await self._write(COMPASS_CALIBRATION.uuid, bytes(payload))

    async def write_inertial_calibration(self, payload: InertialCalibration | bytes) -> None:
        """Write compass_inertial_calibration (an InertialCalibration, or its 54 bytes)."""
        await self._write(COMPASS_INERTIAL_CALIBRATION.uuid, bytes(payload))

    async def send_command(self, command: Command) -> None:
        """Write compass_command (COMMIT, DISCARD, ...)."""
        await self._write(COMPASS_COMMAND.uuid, bytes(command))

    async def write_interval(self, interval: Interval) -> None:
        await self._write(COMPASS_INTERVAL.uuid, bytes(interval))

    async def write_ctrl(self, ctrl: Ctrl) -> None:
        await self._write(COMPASS_CTRL.uuid, bytes(ctrl))

    async def write_refresh(self, refresh: Refresh) -> None:
        await self._write(COMPASS_REFRESH.uuid, bytes(refresh))

    async def _write(self, uuid: str, data: bytes) -> None:
        await self._gatt.write_gatt_char(uuid, data, response=True)

    # ---------------------------------------------------------------- notifications

    def subscribed(self, stream: Stream) -> bool:
        return stream in self._subscribed

    async def subscribe(self, stream: Stream, callback: PayloadCallback) -> None:
        """Deliver `stream`'s notification payloads to `callback` (on the loop). A stream
        already subscribed is unsubscribed first, so a second start subscribes cleanly."""
        gatt: Any = self._gatt
        if stream in self._subscribed:
            with contextlib.suppress(BleakError, ValueError, KeyError):
                await gatt.stop_notify(stream.value)
        await gatt.start_notify(stream.value, lambda _char, data: callback(data))
        self._subscribed.add(stream)

    async def unsubscribe_all(self) -> None:
        """Stop every notification stream, best effort: some bleak backends refuse a second
        subscribe on the same connection, and a link that is gone has nothing to stop."""
        gatt: Any = self._gatt
        for stream in Stream:
            with contextlib.suppress(BleakError, ValueError, KeyError, OSError, TimeoutError):
                await gatt.stop_notify(stream.value)
        self._subscribed.clear()
