"""The link factory: which bleak backend the studio talks through, and finding units on it.

The ONLY place compass_studio learns about the emulator (the only studio module that imports
`firmware_sim`; it also exports the emulator's motions, `sim_scenarios()`, and its site,
`sim_site_lat_lon_deg()`):
- `--sim`: an in-process `firmware_sim.radio.virtual_radio.VirtualRadio` with one `EmulatedUnit`
  (instant link, or the timed link with `link_interval_ms`), reached through the project's
  bleak backend over Bumble (the CLI and the fast tests);
- `--sim` with `sim_process=True` (the GUI): the same unit in a second process
  (`firmware_sim.hosting.start_emulator`: its flags, log, side channel and stop live there),
  reached with the bleak Bumble backend over its TCP HCI address, so a long paint on the GUI
  thread cannot stall the unit (it would drop notifications). It is stopped when the link
  closes; latency comes from its side channel (production times on the loop's clock);
- `--sim` with `units=K`: K emulated units (a tray, `firmware_sim.device.batch`) in-process on
  one virtual radio, one controller on the studio's side for every connection; `Link.for_unit`
  gives each unit's session its own production clock (latency);
- `nvm_dir`: where the emulated unit keeps its NVM (committed calibration), so it survives a
  new link (a new motion); None keeps it in memory. `default_sim_nvm_dir()` is the per-user one;
- `--hci MONIKER`: the same bleak backend over a Bumble HCI transport (e.g.
  `tcp-client:127.0.0.1:PORT` to `python -m firmware_sim serve`, or a real controller);
- neither: bleak's default OS backend (BlueZ / WinRT / CoreBluetooth) and real units.
Everything else in the studio uses `Link.scan`, `Link.find` and `Link.client` (bleak's public
API only). Runs on the program's one asyncio loop.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bleak import BleakClient, BleakScanner
from bleak.backends.device import BLEDevice
from bleak.backends.scanner import AdvertisementData
from bleak.exc import BleakError

from compass_studio.files.paths import user_data_dir
from firmware_sim import FIRST_SERIAL
from protocol.gatt import SERVICE_UUID

log = logging.getLogger(__name__)

DEFAULT_SIM_SCENARIO = "static-flat"
#: Environment variable that overrides `default_sim_nvm_dir()` (tests point it at a temp dir).
SIM_NVM_DIR_ENV = "COMPASS_STUDIO_EMULATOR_DIR"


def sim_scenarios() -> tuple[str, ...]:
    """Motions the emulated unit offers (empty if the emulator is not installed)."""
    try:
        from firmware_sim.world.scenarios import SCENARIOS
    except ImportError:
        return ()
    return tuple(SCENARIOS)


def parse_sim_hard_iron_step(text: str) -> tuple[float, float]:
    """The emulator's `--hard-iron-step UT@S` value as (UT, S); ValueError (one line) when
    malformed or when the emulator is not installed."""
    try:
        from firmware_sim.world.board import parse_hard_iron_step
    except ImportError:
        raise ValueError("the emulator is not installed") from None
    return parse_hard_iron_step(text)


def sim_site_lat_lon_deg() -> tuple[float, float] | None:
    """Where the emulated unit's world model puts it (latitude, longitude deg), or None."""
    try:
        from firmware_sim.world.geomag import TAMPERE
    except ImportError:
        return None
    return (TAMPERE.lat_deg, TAMPERE.lon_deg)


def default_sim_nvm_dir() -> Path:
    """The per-user directory of the emulated units' NVM files ($COMPASS_STUDIO_EMULATOR_DIR,
    else the platform's user data directory / compass-studio / emulator)."""
    override = os.environ.get(SIM_NVM_DIR_ENV)
    if override:
        return Path(override)
    return user_data_dir() / "emulator"


def sim_nvm_path(nvm_dir: Path, serial: int) -> Path:
    """The NVM file of emulated unit `serial` in `nvm_dir` (the name `firmware_sim serve
    --nvm-dir` uses, so both ways of running the emulator share it)."""
    from firmware_sim.device.nvm import nvm_file_name

    return nvm_dir / nvm_file_name(serial)


class LinkError(Exception):
    """No unit found, or the link could not be set up (message says which)."""


@dataclass(frozen=True)
class LinkSpec:
    """How to reach units: the emulator in-process, a Bumble HCI transport, or the OS stack."""

    sim: bool = False
    hci: str | None = None
    scenario: str | None = None
    seed: int = 0
    link_interval_ms: float | None = None
    serial: int = FIRST_SERIAL
    #: sim only: run the emulated unit in a second process, reached over TCP HCI
    sim_process: bool = False
    #: sim only: directory of the emulated unit's NVM file; None = volatile (in memory)
    nvm_dir: Path | None = None
    #: sim only: (UT, S): the emulated board's hard iron changes by UT uT at S s
    hard_iron_step: tuple[float, float] | None = None
    #: sim only: the emulated boards' accelerometers have seeded bias, scale and cross-axis
    #: errors (the default board's accelerometer is ideal)
    accel_errors: bool = False
    #: sim only: how many emulated units share the radio (a tray; serials from `serial` on,
    #: each with its own seeded board and motion: firmware_sim.device.batch), in-process or
    #: in the second process
    units: int = 1

    @property
    def description(self) -> str:
        if self.sim:
            timing = (
                f"timed link {self.link_interval_ms:g} ms" if self.link_interval_ms else "instant"
            )
            where = "in a second process over TCP HCI" if self.sim_process else "in-process"
            step = ""
            if self.hard_iron_step is not None:
                step = f", hard iron +{self.hard_iron_step[0]:g} uT at {self.hard_iron_step[1]:g} s"
            if self.accel_errors:
                step += ", accelerometer errors"
            motion = self.scenario or DEFAULT_SIM_SCENARIO
            what = f"{self.units} emulated units" if self.units > 1 else "emulated unit"
            return f"{what} {where} ({motion}, {timing}{step})"
        if self.hci:
            return f"Bumble HCI {self.hci}"
        return "OS Bluetooth stack"


@dataclass(frozen=True)
class FoundUnit:
    """A unit advertising the compass service."""

    name: str
    address: str
    rssi: int | None
    device: BLEDevice = field(repr=False, compare=False)


def _is_compass(adv: AdvertisementData) -> bool:
    return SERVICE_UUID in (u.lower() for u in adv.service_uuids)


class Link:
    """Scanner/client factory bound to one bleak backend (see module docstring)."""

    def __init__(
        self,
        spec: LinkSpec,
        scanner_kwargs: dict[str, Any],
        client_kwargs: dict[str, Any],
        *,
        packet_produced_s: Callable[[int], float | None] | None = None,
        emulated: Any = None,
        exit_status: Callable[[], int | None] | None = None,
        process_id: int | None = None,
        unit_clocks: dict[str, Callable[[int], float | None]] | None = None,
    ) -> None:
        self.spec = spec
        #: per-unit production clocks by address (upper case), where several units share it
        self._unit_clocks = unit_clocks or {}
        self._exit_status = exit_status
        #: the process serving this link (the emulator's `serve`), where there is one
        self.process_id = process_id
        self._scanner_kwargs = scanner_kwargs
        self._client_kwargs = client_kwargs
        self._packet_produced_s = packet_produced_s
        #: The emulated peripheral (sim only; tests inspect it), or for several units their
        #: VirtualRadio. Never used by the studio itself.
        self.emulated = emulated

    def for_unit(self, address: str) -> Link:
        """This link as one unit's session sees it: the same backend, and that unit's
        production times where the link has several emulated units (latency per unit)."""
        clock = self._unit_clocks.get(address.upper())
        if clock is None:
            return self
        return Link(
            self.spec,
            self._scanner_kwargs,
            self._client_kwargs,
            packet_produced_s=clock,
            emulated=self.emulated,
            exit_status=self._exit_status,
            process_id=self.process_id,
        )

    @property
    def transport_exit_status(self) -> int | None:
        """The exit status of the process behind this link once it died (the emulator's
        `serve`); None while it runs or where there is no such process."""
        return self._exit_status() if self._exit_status is not None else None

    @property
    def latency_measurable(self) -> bool:
        return self._packet_produced_s is not None

    def heading_packet_produced_s(self, first_counter: int) -> float | None:
        """Loop time (s) at which the unit produced the newest sample of the compass_data packet
        starting at `first_counter` (the current run).

        Only the emulator can tell (a side channel, never over BLE); None on real links.
        """
        if self._packet_produced_s is None:
            return None
        return self._packet_produced_s(first_counter)

    def _unavailable(self, exc: BaseException) -> LinkError:
        reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        return LinkError(f"cannot scan on the {self.spec.description}: {reason}")

    async def scan(self, *, timeout_s: float = 5.0) -> list[FoundUnit]:
        """Units advertising the compass service seen within `timeout_s`, strongest first."""
        try:
            found = await BleakScanner.discover(
                timeout=timeout_s,
                return_adv=True,
                service_uuids=[SERVICE_UUID],
                **self._scanner_kwargs,
            )
        except (BleakError, OSError) as exc:
            raise self._unavailable(exc) from exc
        units = [
            FoundUnit(
                name=adv.local_name or device.name or "?",
                address=device.address,
                rssi=adv.rssi,
                device=device,
            )
            for device, adv in found.values()
            if _is_compass(adv)
        ]
        units.sort(key=lambda u: (-(u.rssi if u.rssi is not None else -1000), u.address))
        return units

    async def find(self, address: str | None = None, *, timeout_s: float = 10.0) -> FoundUnit:
        """The unit at `address`, or the first unit advertising the compass service."""
        found: dict[str, FoundUnit] = {}

        def matches(device: BLEDevice, adv: AdvertisementData) -> bool:
            if address is not None:
                ok = device.address.lower() == address.lower()
            else:
                ok = _is_compass(adv)
            if ok:
                found["unit"] = FoundUnit(
                    adv.local_name or device.name or "?", device.address, adv.rssi, device
                )
            return ok

        try:
            device = await BleakScanner.find_device_by_filter(
                matches, timeout=timeout_s, service_uuids=[SERVICE_UUID], **self._scanner_kwargs
            )
        except (BleakError, OSError) as exc:
            raise self._unavailable(exc) from exc
        if device is None or "unit" not in found:
            what = f"unit {address}" if address else "no unit advertising the compass service"
            raise LinkError(f"{what} found within {timeout_s:g} s on the {self.spec.description}")
        return found["unit"]

    def client(
        self,
        unit: FoundUnit,
        *,
        disconnected_callback: Callable[[BleakClient], None] | None = None,
        timeout_s: float = 10.0,
    ) -> BleakClient:
        """A (not yet connected) BleakClient for `unit` on this link's backend."""
        return BleakClient(
            unit.device,
            disconnected_callback=disconnected_callback,
            timeout=timeout_s,
            **self._client_kwargs,
        )


@contextlib.asynccontextmanager
async def open_link(spec: LinkSpec) -> AsyncIterator[Link]:
    """Set up the link described by `spec` for the duration of the block."""
    if spec.sim and spec.hci:
        raise LinkError("--sim and --hci exclude each other")
    if not spec.sim:
        if spec.hci:
            from firmware_sim.radio.bleak_backend import bumble_backend_kwargs, close_shared_hosts

            kwargs = bumble_backend_kwargs(spec.hci)
            try:
                yield Link(spec, kwargs.scanner, kwargs.client)
            finally:
                with contextlib.suppress(Exception):
                    await close_shared_hosts(spec.hci)  # ours only: other links keep theirs
        else:
            yield Link(spec, {}, {})
        return

    if spec.sim_process:
        async with _open_sim_process(spec) as link:
            yield link
        return
    if spec.units > 1:
        async with _open_sim_tray(spec) as link:
            yield link
        return

    from firmware_sim.device.unit import EmulatedUnit
    from firmware_sim.radio.bleak_backend import bumble_backend_kwargs
    from firmware_sim.radio.virtual_radio import VirtualRadio
    from firmware_sim.side_channel import ProductionTimes

    nvm_path = None
    if spec.nvm_dir is not None:
        spec.nvm_dir.mkdir(parents=True, exist_ok=True)
        nvm_path = sim_nvm_path(spec.nvm_dir, spec.serial)
    try:
        unit = EmulatedUnit(
            serial=spec.serial,
            scenario=spec.scenario or DEFAULT_SIM_SCENARIO,
            seed=spec.seed,
            nvm_path=nvm_path,
            hard_iron_step=spec.hard_iron_step,
            accel_errors=spec.accel_errors,
        )
    except (ValueError, KeyError) as exc:
        raise LinkError(f"emulated unit: {exc}") from exc
    radio = VirtualRadio(interval_ms=spec.link_interval_ms)
    try:
        peripheral = await radio.add_unit(unit)
        clock = ProductionTimes()
        clock.follow(peripheral)
        kwargs = bumble_backend_kwargs(radio)
        yield Link(
            spec,
            kwargs.scanner,
            kwargs.client,
            packet_produced_s=clock.produced_s,
            emulated=peripheral,
        )
    finally:
        await radio.close()


@contextlib.asynccontextmanager
async def _open_sim_tray(spec: LinkSpec) -> AsyncIterator[Link]:
    """`spec.units` emulated units in-process on one virtual radio (one controller for the
    studio's side, shared by every connection), each with its own production clock."""
    from firmware_sim.device.batch import batch_units
    from firmware_sim.radio.bleak_backend import bumble_backend_kwargs
    from firmware_sim.radio.virtual_radio import VirtualRadio
    from firmware_sim.side_channel import ProductionTimes

    if spec.nvm_dir is not None:
        spec.nvm_dir.mkdir(parents=True, exist_ok=True)
    try:
        units = batch_units(
            spec.units,
            scenario=spec.scenario or DEFAULT_SIM_SCENARIO,
            seed=spec.seed,
            nvm_dir=spec.nvm_dir,
            first_serial=spec.serial,
            hard_iron_step=spec.hard_iron_step,
            accel_errors=spec.accel_errors,
        )
    except (ValueError, KeyError) as exc:
        raise LinkError(f"emulated units: {exc}") from exc
    radio = VirtualRadio(interval_ms=spec.link_interval_ms)
    try:
        clocks: dict[str, Callable[[int], float | None]] = {}
        for unit in units:
            peripheral = await radio.add_unit(unit)
            clock = ProductionTimes()
            clock.follow(peripheral)
            clocks[peripheral.address.upper()] = clock.produced_s
        kwargs = bumble_backend_kwargs(radio)
        yield Link(spec, kwargs.scanner, kwargs.client, emulated=radio, unit_clocks=clocks)
    finally:
        await radio.close()


@contextlib.asynccontextmanager
async def _open_sim_process(spec: LinkSpec) -> AsyncIterator[Link]:
    """The emulated unit in its own process (`firmware_sim.hosting`), joined over its TCP HCI."""
    from firmware_sim.hosting import EmulatorSpec, EmulatorStartError, start_emulator
    from firmware_sim.radio.bleak_backend import bumble_backend_kwargs, close_shared_hosts

    try:
        emulator = await start_emulator(
            EmulatorSpec(
                scenario=spec.scenario or DEFAULT_SIM_SCENARIO,
                seed=spec.seed,
                interval_ms=spec.link_interval_ms or 0.0,
                nvm_dir=spec.nvm_dir,
                serial=spec.serial,
                hard_iron_step=spec.hard_iron_step,
                accel_errors=spec.accel_errors,
                units=spec.units,
            )
        )
    except EmulatorStartError as exc:
        raise LinkError(str(exc)) from exc
    try:
        kwargs = bumble_backend_kwargs(emulator.address)
        yield Link(
            spec,
            kwargs.scanner,
            kwargs.client,
            # one side channel for every unit: production times only for one unit
            packet_produced_s=emulator.side_channel.produced_s if spec.units == 1 else None,
            exit_status=lambda: emulator.exit_status,
            process_id=emulator.pid,
        )
    finally:
        with contextlib.suppress(Exception):
            await close_shared_hosts(emulator.address)  # our HCI client goes first, cleanly
        await emulator.stop()
