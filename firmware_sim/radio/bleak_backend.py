"""A bleak backend over a Bumble host: how the studio reaches emulated units through bleak.

bleak 3.1 has no Bumble backend, so this module provides one, used only through bleak's public
API (`BleakScanner(backend=BumbleScanner, bumble_link=...)`,
`BleakClient(device, backend=BumbleClient)`):

- `BumbleScanner(BaseBleakScanner)`: scans with the shared Bumble host and reports
  advertisements (local name, service UUIDs, manufacturer/service data, tx power, RSSI).
- `BumbleClient(BaseBleakClient)`: connects, exchanges the MTU (247 by default, `bumble_mtu=`),
  discovers the full service tree, reads, writes with and without response, subscribes to
  notifications, reads/writes descriptors and disconnects. ATT errors surface as bleak's
  `BleakGATTProtocolError` (its `.code` is the ATT error code); timeouts and link failures as
  `BleakError`. Pairing is not supported (the compass service needs none).
- One Bumble host per link is shared by every scanner and client of the process ("the app
  side"): for an in-process `VirtualRadio` it is the radio's `app_device()`; for an HCI moniker
  such as "tcp-client:127.0.0.1:PORT" the transport is opened on first use and kept until
  `close_shared_hosts(moniker)` (that host only) or `close_shared_hosts()` (all of this loop).
- `bumble_backend_kwargs(link)` gives the keyword arguments for BleakScanner and BleakClient.

Runs on the program's single asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
from collections.abc import Callable
from typing import Any, NamedTuple

from bleak.args import SizedBuffer
from bleak.assigned_numbers import CharacteristicPropertyName
from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.client import BaseBleakClient, NotifyCallback
from bleak.backends.descriptor import BleakGATTDescriptor
from bleak.backends.device import BLEDevice
from bleak.backends.scanner import AdvertisementData, AdvertisementDataCallback, BaseBleakScanner
from bleak.backends.service import BleakGATTService, BleakGATTServiceCollection
from bleak.exc import BleakError, BleakGATTProtocolError
from bleak.uuids import normalize_uuid_str
from bumble import att, core, gatt, hci
from bumble.core import AdvertisingData
from bumble.device import Advertisement, Connection, Device, Peer
from bumble.gatt_client import CharacteristicProxy
from bumble.transport import Transport, open_transport

from firmware_sim.radio.virtual_radio import VirtualRadio

logger = logging.getLogger(__name__)

BumbleLink = VirtualRadio | str
"""Where the app-side Bumble host lives: an in-process radio or an HCI transport moniker."""

DEFAULT_MTU = 247
CONNECT_SETUP_MARGIN_S = 2.0
"""Extra time after the connect timeout for the MTU exchange and service discovery."""
APP_TCP_ADDRESS = "C2:00:00:00:00:02"
"""Random static address of the app's host behind a TCP HCI transport."""

_UUID_LIST_TYPES = (
    AdvertisingData.Type.COMPLETE_LIST_OF_16_BIT_SERVICE_CLASS_UUIDS,
    AdvertisingData.Type.INCOMPLETE_LIST_OF_16_BIT_SERVICE_CLASS_UUIDS,
    AdvertisingData.Type.COMPLETE_LIST_OF_32_BIT_SERVICE_CLASS_UUIDS,
    AdvertisingData.Type.INCOMPLETE_LIST_OF_32_BIT_SERVICE_CLASS_UUIDS,
    AdvertisingData.Type.COMPLETE_LIST_OF_128_BIT_SERVICE_CLASS_UUIDS,
    AdvertisingData.Type.INCOMPLETE_LIST_OF_128_BIT_SERVICE_CLASS_UUIDS,
)
_SERVICE_DATA_TYPES = (
    AdvertisingData.Type.SERVICE_DATA_16_BIT_UUID,
    AdvertisingData.Type.SERVICE_DATA_32_BIT_UUID,
    AdvertisingData.Type.SERVICE_DATA_128_BIT_UUID,
)
_PROPERTY_NAMES: tuple[tuple[gatt.Characteristic.Properties, CharacteristicPropertyName], ...] = (
    (gatt.Characteristic.Properties.BROADCAST, "broadcast"),
    (gatt.Characteristic.Properties.READ, "read"),
    (gatt.Characteristic.Properties.WRITE_WITHOUT_RESPONSE, "write-without-response"),
    (gatt.Characteristic.Properties.WRITE, "write"),
    (gatt.Characteristic.Properties.NOTIFY, "notify"),
    (gatt.Characteristic.Properties.INDICATE, "indicate"),
    (gatt.Characteristic.Properties.AUTHENTICATED_SIGNED_WRITES, "authenticated-signed-writes"),
    (gatt.Characteristic.Properties.EXTENDED_PROPERTIES, "extended-properties"),
)


class BackendKwargs(NamedTuple):
    """Keyword arguments for BleakScanner(**scanner) and BleakClient(device, **client)."""

    scanner: dict[str, Any]
    client: dict[str, Any]


def bumble_backend_kwargs(link: BumbleLink) -> BackendKwargs:
    """The `backend=` and link arguments that make bleak talk to `link`.

    `link` is an in-process `VirtualRadio` or an HCI moniker such as "tcp-client:127.0.0.1:PORT".
    """
    if not isinstance(link, VirtualRadio | str):
        raise TypeError(f"bumble link must be a VirtualRadio or a moniker, not {link!r}")
    return BackendKwargs(
        scanner={"backend": BumbleScanner, "bumble_link": link},
        client={"backend": BumbleClient, "bumble_link": link},
    )


# --------------------------------------------------------------------------- shared hosts
@dataclasses.dataclass
class _SharedHost:
    device: Device
    loop: asyncio.AbstractEventLoop
    transport: Transport | None = None
    scanners: int = 0
    lost: bool = False
    on_lost: list[Callable[[], None]] = dataclasses.field(default_factory=list)

    def transport_lost(self) -> None:
        """The HCI transport went away (e.g. the serve process exited): tell the clients."""
        if self.lost:
            return
        self.lost = True
        logger.warning("HCI transport lost")
        for callback in list(self.on_lost):
            callback()
        self.on_lost.clear()


_hosts: dict[tuple[int, str], _SharedHost] = {}
_radio_hosts: dict[int, _SharedHost] = {}
_host_lock: dict[int, tuple[asyncio.AbstractEventLoop, asyncio.Lock]] = {}


def _lock() -> asyncio.Lock:
    loop = asyncio.get_running_loop()
    entry = _host_lock.get(id(loop))
    if entry is None or entry[0] is not loop:
        entry = _host_lock[id(loop)] = (loop, asyncio.Lock())
    return entry[1]


async def shared_host(link: BumbleLink) -> _SharedHost:
    """The app-side Bumble host for `link` (created and powered on at first use)."""
    loop = asyncio.get_running_loop()
    async with _lock():
        if isinstance(link, VirtualRadio):
            cached = _radio_hosts.get(id(link))
            device = await link.app_device()
            if cached is None or cached.device is not device:
                cached = _radio_hosts[id(link)] = _SharedHost(device, loop)
            return cached
        key = (id(loop), link)
        cached = _hosts.get(key)
        if cached is not None and cached.loop is loop and not cached.lost:
            return cached
        logger.info("opening HCI transport %s", link)
        try:
            transport = await open_transport(link)
        except (OSError, ValueError) as exc:  # refused, bad moniker, ...
            raise BleakError(f"cannot open HCI transport {link}: {exc}") from exc
        device = Device.with_hci(
            "compass-studio", hci.Address(APP_TCP_ADDRESS), transport.source, transport.sink
        )
        await device.power_on()
        cached = _hosts[key] = _SharedHost(device, loop, transport)
        transport.source.terminated.add_done_callback(lambda _f: cached.transport_lost())
        return cached


async def close_shared_hosts(link: str | None = None) -> None:
    """Close the HCI transports opened for monikers on this loop (radios close themselves).

    With `link` (a moniker), close only that one host: other links on the loop keep theirs.
    """
    loop = asyncio.get_running_loop()
    for key, host in list(_hosts.items()):
        if key[0] != id(loop) or (link is not None and key[1] != link):
            continue
        del _hosts[key]
        host.lost = True  # closing on purpose: clients are not told
        host.on_lost.clear()
        with contextlib.suppress(Exception):
            await host.device.power_off()
        if host.transport is not None:
            with contextlib.suppress(Exception):
                await host.transport.close()
    if link is not None:
        return
    for key_id, host in list(_radio_hosts.items()):
        if host.loop is loop:
            del _radio_hosts[key_id]
    _host_lock.pop(id(loop), None)


@dataclasses.dataclass(frozen=True)
class BumbleDeviceDetails:
    """`BLEDevice.details` of a device found by BumbleScanner."""

    address: hci.Address
    link: BumbleLink
    advertisement: Advertisement


def _uuid_str(uuid: object) -> str:
    """bleak's spelling (lower-case, 128-bit) of a Bumble UUID."""
    if isinstance(uuid, core.UUID):
        return normalize_uuid_str(uuid.to_hex_str("-"))
    return normalize_uuid_str(str(uuid))


def _address_string(address: hci.Address) -> str:
    return address.to_string(with_type_qualifier=False)


# --------------------------------------------------------------------------- scanner
class BumbleScanner(BaseBleakScanner):
    """bleak scanner backend over the shared Bumble host of `bumble_link`."""

    def __init__(
        self,
        detection_callback: AdvertisementDataCallback | None,
        service_uuids: list[str] | None,
        scanning_mode: str = "active",
        *,
        bumble_link: BumbleLink | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(detection_callback, service_uuids)
        if bumble_link is None:
            raise BleakError("BumbleScanner needs bumble_link=VirtualRadio or 'tcp-client:H:P'")
        self._link = bumble_link
        self._active = scanning_mode != "passive"
        self._host: _SharedHost | None = None

    async def start(self) -> None:
        self.seen_devices = {}
        host = await shared_host(self._link)
        self._host = host
        host.device.on(host.device.EVENT_ADVERTISEMENT, self._on_advertisement)
        if host.scanners == 0:
            await host.device.start_scanning(active=self._active, filter_duplicates=False)
        host.scanners += 1

    async def stop(self) -> None:
        host = self._host
        if host is None:
            return
        self._host = None
        host.device.remove_listener(host.device.EVENT_ADVERTISEMENT, self._on_advertisement)
        host.scanners -= 1
        if host.scanners == 0:
            with contextlib.suppress(Exception):
                await host.device.stop_scanning()

    def _on_advertisement(self, advertisement: Advertisement) -> None:
        data = advertisement.data
        name = data.get(AdvertisingData.Type.COMPLETE_LOCAL_NAME) or data.get(
            AdvertisingData.Type.SHORTENED_LOCAL_NAME
        )
        service_uuids: list[str] = []
        for ad_type in _UUID_LIST_TYPES:
            uuids = data.get(ad_type)
            if isinstance(uuids, list):
                service_uuids.extend(_uuid_str(u) for u in uuids)
        if not self.is_allowed_uuid(service_uuids):
            return
        manufacturer_data: dict[int, bytes] = {}
        for item in data.get_all(AdvertisingData.Type.MANUFACTURER_SPECIFIC_DATA):
            if isinstance(item, tuple) and len(item) == 2:
                manufacturer_data[int(item[0])] = bytes(item[1])
        service_data: dict[str, bytes] = {}
        for ad_type in _SERVICE_DATA_TYPES:
            for entry in data.get_all(ad_type):
                if isinstance(entry, tuple) and len(entry) == 2:
                    service_data[_uuid_str(entry[0])] = bytes(entry[1])
        tx_power = data.get(AdvertisingData.Type.TX_POWER_LEVEL)
        adv = AdvertisementData(
            local_name=str(name) if name is not None else None,
            manufacturer_data=manufacturer_data,
            service_data=service_data,
            service_uuids=service_uuids,
            tx_power=int(tx_power) if tx_power is not None else None,
            rssi=int(advertisement.rssi),
            platform_data=(advertisement,),
        )
        address = _address_string(advertisement.address)
        device = self.create_or_update_device(
            address,
            address,
            adv.local_name,
            BumbleDeviceDetails(advertisement.address, self._link, advertisement),
            adv,
        )
        self.call_detection_callbacks(device, adv)


# --------------------------------------------------------------------------- client
def _gatt_error(exc: BaseException, what: str) -> BleakError:
    if isinstance(exc, att.ATT_Error):
        return BleakGATTProtocolError(exc.error_code)
    if isinstance(exc, TimeoutError | core.TimeoutError):
        return BleakError(f"{what}: timed out")
    return BleakError(f"{what}: {exc}")


def _cancelling() -> bool:
    """Whether our own task is being cancelled. A request's CancelledError otherwise means
    Bumble cancelled the pending request because the link went down, which the OS backends
    report as a BleakError (a CancelledError escaping a job was a traceback and exit 1)."""
    task = asyncio.current_task()
    return task is not None and task.cancelling() > 0


class BumbleClient(BaseBleakClient):
    """bleak client backend over the shared Bumble host of the link the device was found on."""

    def __init__(
        self,
        address_or_ble_device: BLEDevice | str,
        *,
        disconnected_callback: Callable[[], None] | None = None,
        timeout: float = 10.0,
        services: set[str] | None = None,
        bumble_link: BumbleLink | None = None,
        bumble_mtu: int = DEFAULT_MTU,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            address_or_ble_device, disconnected_callback=disconnected_callback, timeout=timeout
        )
        details = (
            address_or_ble_device.details if isinstance(address_or_ble_device, BLEDevice) else None
        )
        if isinstance(details, BumbleDeviceDetails):
            self._peer_address = details.address
            link: BumbleLink | None = bumble_link or details.link
        else:
            self._peer_address = hci.Address(str(self.address), hci.Address.RANDOM_DEVICE_ADDRESS)
            link = bumble_link
        if link is None:
            raise BleakError("BumbleClient needs a device found by BumbleScanner or bumble_link=")
        self._link = link
        self._name = (
            address_or_ble_device.name
            if isinstance(address_or_ble_device, BLEDevice) and address_or_ble_device.name
            else str(self.address)
        )
        self._wanted_services = services
        self._mtu = bumble_mtu
        self._connection: Connection | None = None
        self._peer: Peer | None = None
        self._disconnecting = False
        self._subscribers: dict[int, Callable[[bytes], None]] = {}
        self._host: _SharedHost | None = None

    @property
    def name(self) -> str:
        return self._name

    @property
    def mtu_size(self) -> int:
        connection = self._connection
        return att.ATT_DEFAULT_MTU if connection is None else int(connection.att_mtu)

    @property
    def is_connected(self) -> bool:
        return self._connection is not None

    def _require_peer(self) -> Peer:
        if self._peer is None:
            raise BleakError("Not connected")
        return self._peer

    async def connect(self, pair: bool, **kwargs: Any) -> None:
        if pair:
            logger.warning("BumbleClient: pairing is not supported; connecting without it")
        timeout = float(kwargs.get("timeout", self._timeout))
        host = await shared_host(self._link)
        try:
            # Bumble's own timeout cancels the pending connection at the controller; ours
            # (a little later) bounds the whole set-up including MTU exchange and discovery.
            async with asyncio.timeout(timeout + CONNECT_SETUP_MARGIN_S):
                connection = await host.device.connect(self._peer_address, timeout=timeout)
                self._connection = connection
                self._disconnecting = False
                connection.on(connection.EVENT_DISCONNECTION, self._on_disconnection)
                peer = Peer(connection)
                self._peer = peer
                if self._mtu > att.ATT_DEFAULT_MTU:
                    await peer.request_mtu(self._mtu)
                self.services = await self._discover(peer)
        except BaseException as exc:
            await self._abort_connect()
            if isinstance(exc, asyncio.CancelledError):
                raise
            if isinstance(exc, BleakError):
                raise
            raise _gatt_error(exc, f"connect to {self.address}") from exc
        host.on_lost.append(self._on_transport_lost)
        self._host = host
        logger.info("connected to %s (ATT_MTU %d)", self.address, self.mtu_size)

    def _on_transport_lost(self) -> None:
        if self._connection is not None:
            self._on_disconnection(hci.HCI_CONNECTION_TIMEOUT_ERROR)

    async def _abort_connect(self) -> None:
        connection = self._connection
        self._connection = None
        self._peer = None
        if connection is not None:
            self._disconnecting = True
            with contextlib.suppress(Exception):
                await connection.disconnect()

    async def _discover(self, peer: Peer) -> BleakGATTServiceCollection:
        collection = BleakGATTServiceCollection()
        for service in await peer.discover_services():
            uuid = _uuid_str(service.uuid)
            if self._wanted_services is not None and uuid not in self._wanted_services:
                continue
            bleak_service = BleakGATTService(service, service.handle, uuid)
            collection.add_service(bleak_service)
            for characteristic in await peer.discover_characteristics(service=service):
                bleak_char = BleakGATTCharacteristic(
                    characteristic,
                    characteristic.handle,
                    _uuid_str(characteristic.uuid),
                    [n for flag, n in _PROPERTY_NAMES if flag & characteristic.properties],
                    lambda: self.mtu_size - 3,
                    bleak_service,
                )
                collection.add_characteristic(bleak_char)
                for descriptor in await peer.discover_descriptors(characteristic=characteristic):
                    collection.add_descriptor(
                        BleakGATTDescriptor(
                            descriptor,
                            descriptor.handle,
                            _uuid_str(descriptor.type),
                            bleak_char,
                        )
                    )
        return collection

    def _on_disconnection(self, reason: int) -> None:
        solicited = self._disconnecting
        if self._host is not None:
            with contextlib.suppress(ValueError):
                self._host.on_lost.remove(self._on_transport_lost)
            self._host = None
        self._connection = None
        self._peer = None
        self._subscribers.clear()
        logger.info("disconnected from %s (reason 0x%02X)", self.address, reason)
        if not solicited and self._disconnected_callback is not None:
            self._disconnected_callback()

    async def disconnect(self) -> None:
        connection = self._connection
        if connection is None:
            return
        self._disconnecting = True
        try:
            await connection.disconnect()
        except Exception as exc:
            raise _gatt_error(exc, f"disconnect from {self.address}") from exc
        finally:
            self._connection = None
            self._peer = None

    async def pair(self, *args: Any, **kwargs: Any) -> None:
        raise BleakError("pairing is not supported by the Bumble backend")

    async def unpair(self) -> None:
        raise BleakError("pairing is not supported by the Bumble backend")

    # ------------------------------------------------------------------ I/O
    async def _read(self, handle: int, what: str) -> bytearray:
        peer = self._require_peer()
        try:
            return bytearray(await peer.read_value(handle))
        except asyncio.CancelledError:
            if _cancelling():
                raise
            raise BleakError(f"{what}: the connection was lost") from None
        except Exception as exc:
            raise _gatt_error(exc, what) from exc

    async def _write(self, handle: int, data: SizedBuffer, response: bool, what: str) -> None:
        peer = self._require_peer()
        try:
            await peer.write_value(handle, bytes(data), with_response=response)
        except asyncio.CancelledError:
            if _cancelling():
                raise
            raise BleakError(f"{what}: the connection was lost") from None
        except Exception as exc:
            raise _gatt_error(exc, what) from exc

    async def read_gatt_char(
        self, characteristic: BleakGATTCharacteristic, *, use_cached: bool = False, **kwargs: Any
    ) -> bytearray:
        return await self._read(characteristic.handle, f"read {characteristic.uuid}")

    async def read_gatt_descriptor(
        self, descriptor: BleakGATTDescriptor, *, use_cached: bool = False, **kwargs: Any
    ) -> bytearray:
        return await self._read(descriptor.handle, f"read descriptor {descriptor.handle}")

    async def write_gatt_char(
        self, characteristic: BleakGATTCharacteristic, data: SizedBuffer, response: bool
    ) -> None:
        await self._write(characteristic.handle, data, response, f"write {characteristic.uuid}")

    async def write_gatt_descriptor(
        self, descriptor: BleakGATTDescriptor, data: SizedBuffer
    ) -> None:
        await self._write(descriptor.handle, data, True, f"write descriptor {descriptor.handle}")

    async def start_notify(
        self, characteristic: BleakGATTCharacteristic, callback: NotifyCallback, **kwargs: Any
    ) -> None:
        peer = self._require_peer()
        proxy = characteristic.obj
        if not isinstance(proxy, CharacteristicProxy):
            raise BleakError(f"{characteristic.uuid} was not discovered by this backend")

        def subscriber(value: bytes) -> None:
            callback(bytearray(value))

        old = self._subscribers.pop(characteristic.handle, None)
        try:
            if old is not None:
                await peer.unsubscribe(proxy, old)
            await peer.subscribe(proxy, subscriber, prefer_notify=True)
        except Exception as exc:
            raise _gatt_error(exc, f"start notify {characteristic.uuid}") from exc
        self._subscribers[characteristic.handle] = subscriber

    async def stop_notify(self, characteristic: BleakGATTCharacteristic) -> None:
        peer = self._require_peer()
        proxy = characteristic.obj
        subscriber = self._subscribers.pop(characteristic.handle, None)
        if subscriber is None or not isinstance(proxy, CharacteristicProxy):
            return
        try:
            await peer.unsubscribe(proxy, subscriber)
        except Exception as exc:
            raise _gatt_error(exc, f"stop notify {characteristic.uuid}") from exc
