"""The emulated Oloni unit: device model from sensor physics to characteristic values.

Owns `EmulatedUnit`, `Notification` and `UnitWriteError`. Pure and deterministic: no asyncio, no
Bumble, no clock. Whoever hosts the unit (the GATT peripheral in gatt_server.py, a test, the CLI)
calls it from ONE thread/event loop; the unit's time only moves in `advance()`.

Sample path, as on the device (the thesis's sec. 6; docs/algorithm.md):
physics (physics.Simulator: scenario + board + Earth field + noise + radio interference)
-> quantised counts (physics.to_counts rules) -> FXOS8700CQ/FXAS21002C data registers
(fxos8700.SensorRegisters) -> the driver's burst read (fxos8700.read_compass_sample)
-> the C compass module (native.FirmwareCompass.update) -> its 8-heading FIFO packet on
`compass_data`; raw records on `compass_raw` and accelerometer records on `compass_accel`
(protocol dataclasses), batched per PROTOCOL.md: as many records as the ATT MTU allows, but no
record waits longer than 20 ms.

Control (PROTOCOL.md): ctrl and interval writes are decoded by `protocol` first, so a bad byte
raises `UnitWriteError(att_code)` and nothing changes. Streaming on = pause the step counter,
`FirmwareCompass.start(bus)` (the C driver saves every sensor control register and writes its
own settings through the register emulator); off = `stop(bus)` (registers restored) and the step
counter resumes. A new rate stops and restarts the compass (counter, buffer, filter, FIFO
restart); writing the current rate changes nothing. A calibration write (CRC, version,
plausibility checked by protocol) takes effect at once through `set_stored_calibration` (buffer
and filter restart) and is volatile until COMMIT stores it in NVM (nvm.py); when the central
disconnects before COMMIT, `central_disconnected` reverts it to the committed one. The inertial
calibration (compass_inertial_calibration: accelerometer bias and scale, gyroscope bias) goes
the same way through `set_inertial_calibration` (tilt filter and fused orientation restart);
COMMIT stores both, DISCARD and a disconnect before COMMIT reload both. Partly filled
raw/accel batches are discarded when streaming stops.

While not streaming, `advance()` still moves the unit's time and runs the unit's own activity,
the step counter (50 Hz accelerometer reads through the same registers), and refreshes the
compass's calibration buffer at `compass_refresh`'s rate (default 5 Hz, 0 = off; PROTOCOL.md
section 11a): magnetometer and accelerometer counts on their own grid and noise stream into
`FirmwareCompass.background_update` (not through the register emulator), so the runtime fit
follows a change while no stream runs.

Both read the physics through a physics.SampleGrid (vectorised blocks of >= 64 samples, cached):
the compass on a grid at the current rate (restarted with the rate or the scenario), the step
counter on its own 50 Hz grid and noise stream. Blocks are aligned to the grid, so the bytes the
unit produces depend on the seed, scenario and the sequence of writes and `advance()` calls only.

Ground truth (`truth`) is for tests and benchmarks only; no characteristic carries it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from firmware_sim.device.fxos8700 import SensorRegisters, read_compass_sample
from firmware_sim.device.native import (
    ALL_DIRECTIONS_MASK,
    FIT_MIN_SAMPLES,
    CompassDiagnostics,
    FirmwareCompass,
    FirmwareError,
)
from firmware_sim.device.native import CalibrationState as FwCalibrationState
from firmware_sim.device.nvm import Nvm
from firmware_sim.device.step_counter import STEP_COUNTER_RATE_HZ, StepCounter
from firmware_sim.world.board import BoardDistortion, radio_duty
from firmware_sim.world.geomag import TAMPERE, Location
from firmware_sim.world.physics import SampleBlock, SampleGrid, Simulator, Truth
from protocol import (
    ATT_MTU_DEFAULT,
    ATT_MTU_MAX,
    ATT_VALUE_REJECTED,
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
    PROTOCOL_VERSION,
    AccelFrame,
    AccelMode,
    Calibration,
    CalibrationState,
    Characteristic,
    Command,
    Ctrl,
    HeadingPacket,
    InertialCalibration,
    Interval,
    ProtocolError,
    RawFrame,
    RawRecord,
    Refresh,
    Status,
    StatusFlags,
    local_name,
)
from protocol.scales import (
    ACCEL_MPS2_PER_COUNT,
    MAG_RANGE_COUNTS,
    MAG_UT_PER_COUNT,
)

__all__ = [
    "ATT_READ_NOT_PERMITTED",
    "ATT_WRITE_NOT_PERMITTED",
    "MAX_RECORD_HOLD_S",
    "TRUTH_CAPACITY",
    "EmulatedUnit",
    "Notification",
    "UnitAccessError",
    "UnitWriteError",
    "accel_record",
    "records_per_batch",
]

_log = logging.getLogger(__name__)

ATT_READ_NOT_PERMITTED = 0x02
ATT_WRITE_NOT_PERMITTED = 0x03
#: PROTOCOL.md: a batched record is never held longer than this.
MAX_RECORD_HOLD_S = 0.020
_HOLD_PER_S = 50  # 1 / MAX_RECORD_HOLD_S, integer: PROTOCOL.md sec. 13
#: Truth kept for tests (a ring: the unit may run for hours).
TRUTH_CAPACITY = 1 << 16
_STREAM_STEP_COUNTER = 1
_STREAM_REFRESH = 2
_U32 = 0xFFFFFFFF
#: Interference flag: calibrated |B| off the reference by more than this fraction ...
_INTERFERENCE_FRACTION = 0.15
#: ... averaged over this time; the flag stays up this long after the last deviation.
_INTERFERENCE_TAU_S = 0.1
_INTERFERENCE_HOLD_S = 1.0
_DIAG_EVERY = 8


class UnitAccessError(Exception):
    """A refused read or write; `att_code` is the ATT error the GATT server answers with."""

    def __init__(self, att_code: int, message: str) -> None:
        super().__init__(f"ATT 0x{att_code:02X}: {message}")
        self.att_code = att_code


class UnitWriteError(UnitAccessError):
    """A refused write (the unit's state is unchanged)."""


@dataclass(frozen=True)
class Notification:
    """One notification the unit sends. sample_counter: the full 32-bit counter of the first
    sample in it; time_s: unit time of its newest sample (test side channel, not on the wire)."""

    characteristic: Characteristic
    value: bytes
    sample_counter: int
    time_s: float = 0.0


class _TruthRing:
    """Preallocated ring of per-sample ground truth for produced compass samples."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.n = 0
        self.head = 0
        self.t_s = np.zeros(capacity)
        self.heading_deg = np.zeros(capacity)
        self.roll_deg = np.zeros(capacity)
        self.pitch_deg = np.zeros(capacity)
        self.field_ut = np.zeros((capacity, 3))
        self.interference_ut = np.zeros((capacity, 3))
        self.magnet_active = np.zeros(capacity, dtype=bool)
        self.station = np.zeros(capacity, dtype=np.int64)
        self.steps = np.zeros(capacity, dtype=np.int64)
        self.rotation = np.zeros((capacity, 3, 3))
        self.counter = np.zeros(capacity, dtype=np.int64)

    def push(
        self, block: SampleBlock, i: int, t_s: float, interference: Sequence[float], counter: int
    ) -> None:
        k = self.head
        tr = block.recording.truth
        self.t_s[k] = t_s
        self.heading_deg[k] = tr.heading_deg[i]
        self.roll_deg[k] = tr.roll_deg[i]
        self.pitch_deg[k] = tr.pitch_deg[i]
        self.field_ut[k] = tr.field_ut[i]
        self.interference_ut[k] = interference
        self.magnet_active[k] = tr.magnet_active[i]
        self.station[k] = tr.station[i]
        self.steps[k] = tr.steps[i]
        self.rotation[k] = tr.rotation[i]
        self.counter[k] = counter
        self.head = (k + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)

    def order(self) -> npt.NDArray[np.int64]:
        start = (self.head - self.n) % self.capacity
        return np.asarray((start + np.arange(self.n)) % self.capacity, dtype=np.int64)


class EmulatedUnit:
    """One emulated Oloni unit (see the module docstring)."""

    def __init__(
        self,
        *,
        serial: int = 0x0A11,
        scenario: str = "static-flat",
        seed: int = 0,
        location: Location = TAMPERE,
        noise_ut: float = 0.4,
        nvm_path: Path | None = None,
        firmware_version: tuple[int, int, int] = (1, 0, 0),
        board: BoardDistortion | None = None,
        rate_hz: int = 50,
        connection_interval_s: float = 0.0075,
        hard_iron_step: tuple[float, float] | None = None,
        accel_errors: bool = False,
    ) -> None:
        self.serial = serial
        self.name = local_name(serial)
        self.firmware_version = firmware_version
        self.seed = seed
        self.location = location
        self.noise_ut = noise_ut
        self.board = board if board is not None else BoardDistortion.for_unit(seed)
        if hard_iron_step is not None:  # (UT, S): the hard iron changes at S s of unit time
            self.board = self.board.with_hard_iron_step(*hard_iron_step, seed=seed)
        if accel_errors:  # a typical MEMS accelerometer's bias, scale and cross-axis errors
            self.board = self.board.with_accel_errors(seed)
        self.connection_interval_s = connection_interval_s
        self.registers = SensorRegisters()
        self.step_counter = StepCounter(self.registers)
        self.step_counter.start()
        self.nvm = Nvm(nvm_path, serial=serial)
        self._ctrl = Ctrl()
        self._rate_hz = Interval(rate_hz).rate_hz
        self.compass = FirmwareCompass(rate_hz=rate_hz, filter_on=False, tilt="accel")
        self.compass.stop()  # constructed running without a bus; the unit starts it on demand
        self._calibration = Calibration.none()
        self._inertial = InertialCalibration.none()
        self._field_ema_ut: float | None = None
        self._diag: CompassDiagnostics | None = None
        self._apply_calibration(self.nvm.calibration or Calibration.none())
        self._apply_inertial(self.nvm.inertial or InertialCalibration.none())
        self._radio_active = False
        # time: ticks at the current rate since the last rate change
        self._time_s = 0.0
        self._clock_t0_s = 0.0
        self._clock_k = 0
        self._global_tick = 0
        self._scenario_t0_s = 0.0
        self.simulator = self._make_simulator(scenario)
        self._compass_grid: SampleGrid | None = None  # made on first use at the current rate
        self._duty: tuple[SampleBlock, float, list[float]] | None = None  # radio duty per block
        self._step_grid = self._make_step_grid()
        self._refresh = Refresh()
        self._refresh_grid: SampleGrid | None = None
        # streaming state
        self._counter = 0
        self._dropped = 0
        self._last_packet = bytes(HeadingPacket(0, (None,) * 8))
        self._raw_batch: list[RawRecord] = []
        self._raw_first = 0
        self._accel_batch: list[tuple[float, float, float]] = []
        self._accel_first = 0
        self._saturation_seen = False
        self._interference_until_s = -1.0
        self._truth = _TruthRing(TRUTH_CAPACITY)

    # -- properties ----------------------------------------------------------------------
    @property
    def rate_hz(self) -> int:
        return self._rate_hz

    @property
    def streaming(self) -> bool:
        return self._ctrl.streaming

    @property
    def ctrl(self) -> Ctrl:
        return self._ctrl

    @property
    def sample_period_s(self) -> float:
        return 1.0 / self._rate_hz

    @property
    def time_s(self) -> float:
        """Unit time (s) of the latest tick."""
        return self._time_s

    @property
    def scenario(self) -> str:
        return self.simulator.scenario_name

    @property
    def calibration(self) -> Calibration:
        """The calibration in RAM (what a read of compass_calibration returns)."""
        return self._calibration

    @property
    def inertial_calibration(self) -> InertialCalibration:
        """The inertial calibration in RAM (what a read of compass_inertial_calibration
        returns)."""
        return self._inertial

    @property
    def samples_dropped(self) -> int:
        return self._dropped

    @property
    def radio_active(self) -> bool:
        return self._radio_active

    @property
    def truth(self) -> Truth:
        """Ground truth of the compass samples produced so far (the last TRUTH_CAPACITY), with
        `sample_counter` set (the counter each sample carried) and t_s in unit time."""
        r = self._truth
        idx = r.order()
        return Truth(
            t_s=r.t_s[idx],
            heading_deg=r.heading_deg[idx],
            roll_deg=r.roll_deg[idx],
            pitch_deg=r.pitch_deg[idx],
            field_ut=r.field_ut[idx],
            board=self.board,
            interference_ut=r.interference_ut[idx],
            magnet_active=r.magnet_active[idx],
            earth=self.simulator.earth,
            station=r.station[idx],
            steps=r.steps[idx],
            rotation=r.rotation[idx],
            sample_counter=r.counter[idx],
        )

    # -- scenario ------------------------------------------------------------------------
    def _make_simulator(self, scenario: str) -> Simulator:
        return Simulator(
            scenario,
            seed=self.seed,
            location=self.location,
            noise_ut=self.noise_ut,
            board=self.board,
            connection_interval_s=self.connection_interval_s,
        )

    def _make_step_grid(self) -> SampleGrid:
        return SampleGrid(
            self.simulator,
            rate_hz=STEP_COUNTER_RATE_HZ,
            scenario_t0_s=self._scenario_t0_s,
            stream=_STREAM_STEP_COUNTER,
            with_gyro=False,
        )

    def _make_compass_grid(self) -> SampleGrid:
        # grid sample k = tick k since the last rate change; noise keyed by the global tick
        return SampleGrid(
            self.simulator,
            rate_hz=self._rate_hz,
            origin_s=self._clock_t0_s,
            scenario_t0_s=self._scenario_t0_s,
            index_origin=self._global_tick - self._clock_k,
        )

    def _make_refresh_grid(self) -> SampleGrid:
        return SampleGrid(
            self.simulator,
            rate_hz=self._refresh.rate_hz,
            scenario_t0_s=self._scenario_t0_s,
            stream=_STREAM_REFRESH,
            with_gyro=False,
        )

    def set_scenario(self, scenario: str) -> None:
        """Switch to another motion; its scenario time starts now. Streaming continues."""
        self.simulator = self._make_simulator(scenario)
        self._scenario_t0_s = self._time_s
        self._compass_grid = None
        self._step_grid = self._make_step_grid()
        self._refresh_grid = None

    # -- GATT reads and writes -------------------------------------------------------------
    def read(self, characteristic: Characteristic) -> bytes:
        uuid = characteristic.uuid
        if uuid == COMPASS_DATA.uuid:
            return self._last_packet
        if uuid == COMPASS_CTRL.uuid:
            return bytes(self._ctrl)
        if uuid == COMPASS_INTERVAL.uuid:
            return bytes(Interval(self._rate_hz))
        if uuid == COMPASS_CALIBRATION.uuid:
            return bytes(self._calibration)
        if uuid == COMPASS_INERTIAL_CALIBRATION.uuid:
            return bytes(self._inertial)
        if uuid == COMPASS_STATUS.uuid:
            return bytes(self.status())
        if uuid == COMPASS_REFRESH.uuid:
            return bytes(self._refresh)
        raise UnitAccessError(ATT_READ_NOT_PERMITTED, f"{characteristic.name} is not readable")

    def write(self, characteristic: Characteristic, data: bytes) -> None:
        """Apply a client write; UnitWriteError(att_code) leaves the state unchanged."""
        uuid = characteristic.uuid
        data = bytes(data)
        try:
            if uuid == COMPASS_CTRL.uuid:
                self._set_ctrl(Ctrl.from_bytes(data))
            elif uuid == COMPASS_INTERVAL.uuid:
                self._set_rate(Interval.from_bytes(data).rate_hz)
            elif uuid == COMPASS_CALIBRATION.uuid:
                self._apply_calibration(Calibration.from_bytes(data))
            elif uuid == COMPASS_INERTIAL_CALIBRATION.uuid:
                self._apply_inertial(InertialCalibration.from_bytes(data))
            elif uuid == COMPASS_COMMAND.uuid:
                self._command(Command.decode(data))
            elif uuid == COMPASS_REFRESH.uuid:
                self._set_refresh(Refresh.from_bytes(data))
            else:
                raise UnitWriteError(
                    ATT_WRITE_NOT_PERMITTED, f"{characteristic.name} is not writable"
                )
        except ProtocolError as exc:
            _log.info("%s: write to %s refused: %s", self.name, characteristic.name, exc)
            raise UnitWriteError(exc.att_error, str(exc)) from exc
        except FirmwareError as exc:  # not expected after protocol validation
            _log.warning("%s: firmware refused %s: %s", self.name, characteristic.name, exc)
            raise UnitWriteError(ATT_VALUE_REJECTED, str(exc)) from exc

    def _set_ctrl(self, new: Ctrl) -> None:
        old = self._ctrl
        if old.streaming and not new.streaming:
            self._stop_compass()
        if new.filter_on != old.filter_on:
            self.compass.set_filter(new.filter_on)
        if new.tilt != old.tilt:
            # while running, the C driver (de)configures the gyroscope through the bus it got
            self.compass.set_tilt(new.tilt.label)
        if new.raw_on != old.raw_on:
            self._raw_batch.clear()
        if new.accel_mode != old.accel_mode:
            self._accel_batch.clear()
        self._ctrl = new
        if new.streaming and not old.streaming:
            self._start_compass()
        _log.info("%s: ctrl 0x%02X", self.name, new.value)

    def _restart_stream_state(self) -> None:
        self._counter = 0
        self._dropped = 0
        self._raw_batch.clear()
        self._accel_batch.clear()
        self._diag = None
        self._field_ema_ut = None

    def _start_compass(self) -> None:
        self.step_counter.pause()
        self.compass.start(self.registers)
        self._restart_stream_state()
        self._saturation_seen = False
        self._interference_until_s = -1.0

    def _stop_compass(self) -> None:
        self.compass.stop(self.registers)
        self._raw_batch.clear()
        self._accel_batch.clear()
        self.step_counter.resume()

    def _set_rate(self, rate_hz: int) -> None:
        if rate_hz == self._rate_hz:
            return
        # running: the C module stops (registers restored) and restarts through its bus
        self.compass.set_rate(rate_hz)
        if self.streaming:
            self._restart_stream_state()
        self._rate_hz = rate_hz
        self._clock_t0_s = self._time_s
        self._clock_k = 0
        self._compass_grid = None
        _log.info("%s: rate %d Hz", self.name, rate_hz)

    def _set_refresh(self, refresh: Refresh) -> None:
        if refresh != self._refresh:
            self._refresh = refresh
            self._refresh_grid = None
            _log.info("%s: buffer refresh %d Hz while not streaming", self.name, refresh.rate_hz)

    def _apply_calibration(self, cal: Calibration) -> None:
        if cal.model == 0:
            self.compass.clear_stored_calibration()
        else:
            self.compass.set_stored_calibration(
                np.array(cal.offset_ut, dtype=np.float64),
                np.array(cal.soft_iron_inverse, dtype=np.float64),
            )
        self._calibration = cal
        self._field_ema_ut = None
        self._diag = None

    def _apply_inertial(self, cal: InertialCalibration) -> None:
        self.compass.set_inertial_calibration(
            cal.accel_bias_mps2 if cal.has_accel else None,
            cal.accel_scale if cal.has_accel else None,
            cal.gyro_bias_radps if cal.has_gyro else None,
        )
        self._inertial = cal

    def _committed(self) -> tuple[Calibration, InertialCalibration]:
        """What non-volatile memory holds (none where it holds nothing)."""
        return (
            self.nvm.calibration or Calibration.none(),
            self.nvm.inertial or InertialCalibration.none(),
        )

    def _uncommitted(self) -> bool:
        cal, inertial = self._committed()
        return bytes(self._calibration) != bytes(cal) or bytes(self._inertial) != bytes(inertial)

    def _command(self, command: Command) -> None:
        if command is Command.COMMIT:
            try:
                self.nvm.store(self._calibration, self._inertial)
            except OSError as exc:
                _log.error("%s: NVM write failed: %s", self.name, exc)
                raise UnitWriteError(ATT_VALUE_REJECTED, f"NVM write failed: {exc}") from exc
        elif command is Command.DISCARD:
            cal, inertial = self._committed()
            self._apply_calibration(cal)
            self._apply_inertial(inertial)
        elif command is Command.CLEAR:
            self._apply_calibration(Calibration.none())
        _log.info("%s: command %s", self.name, command.name)

    # -- link hooks ----------------------------------------------------------------------
    def central_disconnected(self) -> None:
        """The central's connection ended (PROTOCOL.md section 15): a calibration (magnetic or
        inertial) written or cleared but not committed is reverted to the committed one (none
        if NVM holds none), so the unit never keeps running a calibration nobody verified and
        committed."""
        if not self._uncommitted():
            return
        committed, inertial = self._committed()
        if bytes(self._inertial) != bytes(inertial):
            self._apply_inertial(inertial)
        if bytes(self._calibration) != bytes(committed):
            self._apply_calibration(committed)
        _log.info(
            "%s: central gone, uncommitted calibration reverted to %s",
            self.name,
            f"the committed model {committed.model}" if committed.model else "none",
        )

    def report_dropped(self, n_samples: int) -> None:
        """The link could not take n samples' worth of notifications (back-pressure)."""
        if n_samples < 0:
            raise ValueError("n_samples must be >= 0")
        self._dropped = (self._dropped + n_samples) & _U32

    def set_radio_activity(
        self, active: bool, *, connection_interval_s: float | None = None
    ) -> None:
        """The transmitter is (not) active; while it is, its interference pulses at the
        connection-event rate (`connection_interval_s`, default the constructor's)."""
        self._radio_active = bool(active)
        if connection_interval_s is not None:
            if not connection_interval_s > 0:
                raise ValueError("connection_interval_s must be > 0")
            self.connection_interval_s = connection_interval_s

    # -- status --------------------------------------------------------------------------
    def diagnostics(self) -> CompassDiagnostics:
        """The firmware's diagnostics (tests and tools; the link sees `status()` only)."""
        return self.compass.diagnostics()

    def status(self) -> Status:
        d = self.compass.diagnostics()
        flags = StatusFlags(0)
        if self._saturation_seen or d.saturation_seen:
            flags |= StatusFlags.SATURATION
        if self._time_s <= self._interference_until_s:
            flags |= StatusFlags.INTERFERENCE
        if self.streaming and (
            d.buffer_count < FIT_MIN_SAMPLES or d.directions_mask != ALL_DIRECTIONS_MASK
        ):
            flags |= StatusFlags.BUFFER_FILLING  # no runtime fit can be attempted yet
        nvm_cal = self.nvm.calibration
        if nvm_cal is not None:
            flags |= StatusFlags.CALIBRATION_IN_NVM
        if self._uncommitted():  # magnetic or inertial (PROTOCOL.md sections 9 and 9a)
            flags |= StatusFlags.CALIBRATION_UNCOMMITTED
        if self.nvm.load_error is not None:
            flags |= StatusFlags.NVM_ERROR  # NVM unreadable at power-on; cleared by a COMMIT
        has_fit = d.calibration_state in (
            FwCalibrationState.RUNTIME,
            FwCalibrationState.STORED_AND_RUNTIME,
        )
        fit_error: float | None = None
        field: float | None = None
        if has_fit and math.isfinite(d.fit_error_pct) and math.isfinite(d.field_ut):
            fit_error, field = d.fit_error_pct, d.field_ut
        elif self._calibration.model != 0:
            fit_error, field = self._calibration.fit_error_pct, self._calibration.field_ut
        return Status(
            protocol_version=PROTOCOL_VERSION,
            firmware_version=self.firmware_version,
            serial=self.serial,
            rate_hz=self._rate_hz,
            ctrl=self._ctrl,
            calibration_state=CalibrationState(int(d.calibration_state)),
            fit_status=int(d.fit_status),
            fit_error_pct=max(fit_error, 0.0) if fit_error is not None else None,
            field_ut=max(field, 0.0) if field is not None else None,
            flags=flags,
            buffer_count=min(int(d.buffer_count), 0xFFFF),
            samples_produced=int(d.samples_produced) & _U32,
            samples_dropped=self._dropped,
        )

    # -- time ----------------------------------------------------------------------------
    def advance(self, n_samples: int = 1, *, mtu: int = ATT_MTU_DEFAULT) -> list[Notification]:
        """Run the unit for n sample periods at the current rate; return the notifications of
        the streams that are on (compass_data whenever a FIFO packet completes)."""
        if n_samples < 0:
            raise ValueError("n_samples must be >= 0")
        if not ATT_MTU_DEFAULT <= mtu <= ATT_MTU_MAX:
            raise ValueError(f"ATT MTU {mtu} outside {ATT_MTU_DEFAULT}..{ATT_MTU_MAX}")
        notes: list[Notification] = []
        for _ in range(n_samples):
            t_prev = self._time_s
            self._clock_k += 1
            self._global_tick += 1
            self._time_s = self._clock_t0_s + self._clock_k / self._rate_hz
            if self.streaming:
                self._compass_sample(mtu, notes)
            else:
                if self.step_counter.active:
                    self._step_counter_samples(t_prev, self._time_s)
                if self._refresh.rate_hz:
                    self._refresh_samples(t_prev, self._time_s)
        return notes

    def _block_for_tick(self) -> tuple[SampleBlock, int]:
        grid = self._compass_grid
        if grid is None:
            grid = self._compass_grid = self._make_compass_grid()
        return grid.at(self._clock_k)

    def _interference_now(self, block: SampleBlock, i: int) -> tuple[float, float, float]:
        """Radio interference (uT) on sample i of the block (duty computed per block)."""
        if not self._radio_active:
            return (0.0, 0.0, 0.0)
        cached = self._duty
        if cached is None or cached[0] is not block or cached[1] != self.connection_interval_s:
            duty_block = radio_duty(
                block.t_s,
                interval_s=self.connection_interval_s,
                phase_s=self.simulator.radio_phase_s,
            )
            cached = self._duty = (block, self.connection_interval_s, duty_block.tolist())
        duty: float = cached[2][i]
        v = self.board.radio_interference_ut
        return (float(v[0]) * duty, float(v[1]) * duty, float(v[2]) * duty)

    def _compass_sample(self, mtu: int, notes: list[Notification]) -> None:
        block, i = self._block_for_tick()
        t = self._time_s
        mag_ut = block.recording.mag_ut[i]
        interference = self._interference_now(block, i)
        mag_counts = [
            max(
                -MAG_RANGE_COUNTS,
                min(MAG_RANGE_COUNTS, round((mag_ut[a] + interference[a]) / MAG_UT_PER_COUNT)),
            )
            for a in range(3)
        ]
        accel_counts: list[int] = block.counts.accel[i].tolist()
        gyro_on = self._ctrl.gyro_on
        gyro_counts: list[int] | None = block.counts.gyro[i].tolist() if gyro_on else None
        self.registers.load_sample(mag_counts, accel_counts, gyro_counts)
        mag, accel, gyro = read_compass_sample(self.registers, with_gyro=gyro_on)
        out = self.compass.update(mag, accel, gyro)
        counter = self._counter
        self._counter = (self._counter + 1) & _U32
        self._truth.push(block, i, t, interference, counter)
        if out.saturated:
            self._saturation_seen = True
        self._track_interference(mag, t)
        if out.packet is not None:
            self._last_packet = out.packet
            first = HeadingPacket.from_bytes(out.packet).first_counter
            notes.append(Notification(COMPASS_DATA, out.packet, first, t))
        per_batch = records_per_batch(self._rate_hz)
        if self._ctrl.raw_on:
            if not self._raw_batch:
                self._raw_first = counter
            self._raw_batch.append(RawRecord(mag, accel, gyro))
            n = len(self._raw_batch)
            if n >= min(RawFrame.max_records(mtu), per_batch):
                frame = RawFrame(self._raw_first & 0xFFFF, tuple(self._raw_batch))
                notes.append(Notification(COMPASS_RAW, bytes(frame), self._raw_first, t))
                self._raw_batch.clear()
        mode = self._ctrl.accel_mode
        if mode is not AccelMode.OFF:
            if not self._accel_batch:
                self._accel_first = counter
            self._accel_batch.append(accel_record(mode, accel))
            n = len(self._accel_batch)
            if n >= min(AccelFrame.max_records(mtu), per_batch):
                aframe = AccelFrame.from_values(self._accel_first, mode, self._accel_batch)
                notes.append(Notification(COMPASS_ACCEL, bytes(aframe), self._accel_first, t))
                self._accel_batch.clear()

    def _track_interference(self, mag: Sequence[int], t_s: float) -> None:
        """Flag interference when the calibrated |B| leaves the reference field (the unit's
        runtime fit, else the stored calibration's) by more than 15 % for ~0.1 s."""
        if self._diag is None or self._counter % _DIAG_EVERY == 0:
            self._diag = self.compass.diagnostics()
        d = self._diag
        cal = self._calibration
        runtime = d.calibration_state in (
            FwCalibrationState.RUNTIME,
            FwCalibrationState.STORED_AND_RUNTIME,
        )
        if runtime and math.isfinite(d.field_ut) and d.field_ut > 0:
            reference = d.field_ut
        elif cal.model != 0:
            reference = cal.field_ut
        else:
            return
        b = [m * MAG_UT_PER_COUNT - o for m, o in zip(mag, cal.offset_ut, strict=True)]
        w = cal.soft_iron_inverse
        bc = [w[r][0] * b[0] + w[r][1] * b[1] + w[r][2] * b[2] for r in range(3)]
        if runtime:
            bc = [bc[k] - d.hard_iron_ut[k] for k in range(3)]
        magnitude = math.sqrt(bc[0] * bc[0] + bc[1] * bc[1] + bc[2] * bc[2])
        alpha = min(1.0, (1.0 / self._rate_hz) / _INTERFERENCE_TAU_S)
        ema = self._field_ema_ut
        ema = magnitude if ema is None else ema + alpha * (magnitude - ema)
        self._field_ema_ut = ema
        if abs(ema - reference) > _INTERFERENCE_FRACTION * reference:
            self._interference_until_s = t_s + _INTERFERENCE_HOLD_S

    def _refresh_samples(self, t_prev_s: float, t_now_s: float) -> None:
        """The calibration buffer's background samples due in (t_prev, t_now] (PROTOCOL.md
        section 11a): magnetometer and accelerometer counts in the compass's scales. Not through
        the register emulator: the sensors' low-rate refresh configuration (hybrid mode at a
        low ODR beside the step counter's accelerometer) is not modelled at register level."""
        rate = self._refresh.rate_hz
        j0 = math.floor(t_prev_s * rate + 1e-9) + 1
        j1 = math.floor(t_now_s * rate + 1e-9)
        if j1 < j0:
            return
        grid = self._refresh_grid
        if grid is None:
            grid = self._refresh_grid = self._make_refresh_grid()
        for j in range(j0, j1 + 1):
            block, i = grid.at(j)
            self.compass.background_update(block.counts.mag[i], block.counts.accel[i])

    def _step_counter_samples(self, t_prev_s: float, t_now_s: float) -> None:
        j0 = math.floor(t_prev_s * STEP_COUNTER_RATE_HZ + 1e-9) + 1
        j1 = math.floor(t_now_s * STEP_COUNTER_RATE_HZ + 1e-9)
        if j1 < j0:
            return
        grid = self._step_grid
        for j in range(j0, j1 + 1):
            block, i = grid.at(j)
            counts = block.counts
            self.registers.load_sample(counts.mag[i].tolist(), counts.accel[i].tolist(), None)
            self.step_counter.on_sample()


def records_per_batch(rate_hz: int) -> int:
    """Records per raw/accel notification by the 20 ms rule (before the MTU cap):
    1 + floor(rate_hz / 50), so the n-th record waits (n - 1) / rate_hz <= 20 ms."""
    return 1 + rate_hz // _HOLD_PER_S


def accel_record(mode: AccelMode, accel_counts: Sequence[int]) -> tuple[float, float, float]:
    """One compass_accel record's value from accelerometer counts: specific force in m/s^2, or
    each axis' angle to the horizontal in degrees (asin(a_i / |a|); |a| = 0 gives zeros).
    AccelFrame.from_values rounds it to the wire's 0.01."""
    if mode is AccelMode.MPS2:
        x, y, z = (c * ACCEL_MPS2_PER_COUNT for c in accel_counts)
        return x, y, z
    norm = math.sqrt(sum(float(c) * float(c) for c in accel_counts))
    if norm == 0.0:
        return 0.0, 0.0, 0.0
    x, y, z = (math.degrees(math.asin(max(-1.0, min(1.0, c / norm)))) for c in accel_counts)
    return x, y, z
