"""Sensor physics of the emulated Oloni unit: what its accelerometer, gyroscope and magnetometer
measure while a scenario moves it, plus the ground truth.

Owns `simulate()`, `Simulator` (the same physics evaluated at arbitrary sample times, used by
the unit), `SampleGrid` (a Simulator sampled on a regular time grid in cached vectorised blocks:
the emulated unit's compass stream and its idle step counter read through one), `Truth`,
`Recording`, `SensorCounts` and `to_counts()` (quantisation and saturation as the sensor part
does it). Pure numpy, vectorised, deterministic; a Simulator or SampleGrid belongs to one thread
at a time (small caches inside).

Frames (see scenarios.py): device x forward, y left, z up; world NWU aligned with magnetic north.
- accelerometer: specific force in the device frame, f = R^T (a_world + g up): flat and still
  reads +9.80665 m/s^2 on z (through the board's accelerometer errors, if it has any);
- gyroscope: body rates (right-hand rule, rad/s) with R' = R [w]x, plus the board's bias. With
  a sample rate (`rate_hz` > 0) through the part's output low-pass: the FXAS21002C's digital
  filter cuts off at ODR / 3.125 with the CTRL_REG0 bandwidth bits the firmware writes (00;
  datasheet, CTRL_REG0 BW table: 256 Hz at 800 Hz ODR ... 4 Hz at 12.5 Hz), whose low-frequency
  group delay as a single pole is 1 / (2 pi ODR / 3.125) = 0.497 output periods. Modelled as the
  mean body rate over the last output period (the constant rate that turns the orientation one
  period ago into today's): a group delay of exactly half a period, -3 dB at 0.44 ODR, and the
  rate stays an element-wise function of the sample time. The datasheet gives no group delay
  figure; this is the estimate. Without a rate, the rate at the instant;
- magnetometer: Br = W Bc + V + radio interference + noise (uT), Bc = R^T (Earth + magnet);
- heading: magnetic heading of x, clockwise from magnetic north, [0, 360).

Randomness: every noise sample is drawn from a counter-based stream keyed by (seed, stream,
sample index), so the same seed, scenario and sample indices give the same bytes however the
samples are requested in chunks; a longer simulation starts with the shorter one. Every other
quantity is an element-wise function of the sample time, so a sample's value does not depend on
which other samples were computed with it (up to the last bit of a BLAS matrix product, which
may round a one-row request differently); SampleGrid blocks are aligned to fixed multiples of
the block length, so the same grid gives the same bits whatever the request pattern.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from firmware_sim.world.board import BoardDistortion, radio_duty
from firmware_sim.world.geomag import TAMPERE, EarthField, Location, earth_field, wmm_model
from firmware_sim.world.scenarios import SCENARIOS, euler_from_matrix, make_scenario
from protocol.scales import (
    ACCEL_MPS2_PER_COUNT,
    ACCEL_RANGE_COUNTS,
    GYRO_DPS_PER_COUNT,
    GYRO_NOT_MEASURED,
    GYRO_RANGE_COUNTS,
    MAG_RANGE_COUNTS,
    MAG_UT_PER_COUNT,
    STANDARD_GRAVITY_MPS2,
)

__all__ = [
    "SCENARIOS",
    "TAMPERE",
    "BoardDistortion",
    "EarthField",
    "Location",
    "Recording",
    "SampleBlock",
    "SampleGrid",
    "SensorCounts",
    "Simulator",
    "Truth",
    "earth_field",
    "gyro_odr_hz",
    "simulate",
    "to_counts",
    "wmm_model",
]

_log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
Int16Array = npt.NDArray[np.int16]

#: Accelerometer noise (FXOS8700CQ 126 ug/sqrt(Hz) at ~100 Hz bandwidth).
DEFAULT_ACCEL_NOISE_MPS2 = 0.012
#: Gyroscope noise (FXAS21002C 0.025 dps/sqrt(Hz) at ~100 Hz bandwidth).
DEFAULT_GYRO_NOISE_RADPS = 0.0045

#: FXAS21002C output data rates the firmware's driver uses (datasheet: 12.5-800 Hz; the driver
#: picks the slowest at or above the stream's rate, at most 200 Hz).
GYRO_ODRS_HZ = (12.5, 25.0, 50.0, 100.0, 200.0)

_NOISE_BLOCK = 1024
_NOISE_COLUMNS = 9  # mag xyz, accel xyz, gyro xyz
_NOISE_CACHE_BLOCKS = 4  # per Simulator: a few streams running side by side
#: SampleGrid default block: this much sample time, but at least _GRID_MIN_SAMPLES samples
#: (Simulator.sample costs ~0.3 ms per call plus a few us per sample).
GRID_BLOCK_S = 0.25
_GRID_MIN_SAMPLES = 64
_STREAM_SENSOR = 0x5E45
_STREAM_RADIO = 0x4AD10
_DIFF_STEP_S = 1e-4  # orientation central difference
_ACCEL_STEP_S = 2e-3  # position second difference


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of a recording (never sent over BLE).

    heading_deg, roll_deg, pitch_deg: (N,) of the device (see scenarios.py for the angles);
    field_ut: (N, 3) external field (Earth + magnet) in the device frame; interference_ut: (N, 3)
    radio field added on the board; magnet_active: (N,) bool; station: (N,) int (turntable
    station index, -1 while moving or in other scenarios); steps: (N,) int steps taken so far.
    """

    t_s: FloatArray
    heading_deg: FloatArray
    roll_deg: FloatArray
    pitch_deg: FloatArray
    field_ut: FloatArray
    board: BoardDistortion
    interference_ut: FloatArray
    magnet_active: BoolArray
    earth: EarthField
    station: IntArray
    steps: IntArray
    rotation: FloatArray  # (N, 3, 3) device -> world (NWU, magnetic north)
    sample_counter: IntArray | None = None  # EmulatedUnit.truth: the counter each sample carried


@dataclass(frozen=True, eq=False)
class Recording:
    """What the sensors measure, in physical units before quantisation (`to_counts` for that)."""

    t_s: FloatArray
    accel_mps2: FloatArray
    gyro_radps: FloatArray
    mag_ut: FloatArray
    truth: Truth
    rate_hz: float

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def counts(self, *, with_gyro: bool = True) -> SensorCounts:
        return to_counts(self.accel_mps2, self.gyro_radps if with_gyro else None, self.mag_ut)


@dataclass(frozen=True, eq=False)
class SensorCounts:
    """Samples as the sensor registers hold them, in the compass configuration's scales
    (protocol.scales): mag 0.1 uT, accel 1/1024 g, gyro 1/16 deg/s; all (N, 3) int16.
    saturated: (N,) a mag axis at +-MAG_RANGE_COUNTS or an accel axis at its 14-bit limit."""

    mag: Int16Array
    accel: Int16Array
    gyro: Int16Array
    saturated: BoolArray

    def __len__(self) -> int:
        return int(self.mag.shape[0])


def to_counts(
    accel_mps2: npt.ArrayLike, gyro_radps: npt.ArrayLike | None, mag_ut: npt.ArrayLike
) -> SensorCounts:
    """Quantise (round to nearest) and saturate like the parts: mag clamps at +-1200 uT, accel
    at the 14-bit range (-8192..8191 at 1/1024 g: +-8 g), gyro at +-2000 deg/s. gyro None ->
    every gyro axis GYRO_NOT_MEASURED. Inputs (N, 3) or (3,)."""
    mag = np.atleast_2d(np.asarray(mag_ut, dtype=np.float64))
    acc = np.atleast_2d(np.asarray(accel_mps2, dtype=np.float64))
    mag_c = np.clip(np.rint(mag / MAG_UT_PER_COUNT), -MAG_RANGE_COUNTS, MAG_RANGE_COUNTS)
    acc_c = np.clip(
        np.rint(acc / ACCEL_MPS2_PER_COUNT), -ACCEL_RANGE_COUNTS - 1, ACCEL_RANGE_COUNTS
    )
    if gyro_radps is None:
        gyr_c = np.full(mag_c.shape, GYRO_NOT_MEASURED, dtype=np.float64)
    else:
        gyr = np.atleast_2d(np.asarray(gyro_radps, dtype=np.float64))
        gyr_c = np.clip(
            np.rint(np.degrees(gyr) / GYRO_DPS_PER_COUNT), -GYRO_RANGE_COUNTS, GYRO_RANGE_COUNTS
        )
    saturated = np.any(np.abs(mag_c) >= MAG_RANGE_COUNTS, axis=1) | np.any(
        (acc_c >= ACCEL_RANGE_COUNTS) | (acc_c <= -ACCEL_RANGE_COUNTS - 1), axis=1
    )
    return SensorCounts(
        mag=mag_c.astype(np.int16),
        accel=acc_c.astype(np.int16),
        gyro=gyr_c.astype(np.int16),
        saturated=np.asarray(saturated, dtype=bool),
    )


def noise_block(seed: int, stream: int, index: npt.ArrayLike, columns: int) -> FloatArray:
    """Standard normal draws (len(index), columns) keyed by (seed, stream, sample index)."""
    idx = np.asarray(index, dtype=np.int64).reshape(-1)
    out = np.empty((idx.size, columns))
    if idx.size == 0:
        return out
    blocks = idx // _NOISE_BLOCK
    for b in np.unique(blocks):
        sel = blocks == b
        block = _noise_rows(seed, stream, int(b), columns)
        out[sel] = block[idx[sel] - int(b) * _NOISE_BLOCK]
    return out


def _noise_rows(seed: int, stream: int, block: int, columns: int) -> FloatArray:
    """The _NOISE_BLOCK rows of noise block `block` (sample indices block * _NOISE_BLOCK ...)."""
    gen = np.random.default_rng([stream, seed, block])
    return gen.standard_normal((_NOISE_BLOCK, columns))


class _NoiseCache:
    """noise_block() with the last few generated blocks kept (generating one costs ~0.2 ms)."""

    def __init__(self, seed: int, columns: int) -> None:
        self._seed = seed
        self._columns = columns
        self._blocks: dict[tuple[int, int], FloatArray] = {}

    def draw(self, stream: int, index: npt.ArrayLike) -> FloatArray:
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        out = np.empty((idx.size, self._columns))
        if idx.size == 0:
            return out
        b_first = int(idx.min()) // _NOISE_BLOCK
        b_last = int(idx.max()) // _NOISE_BLOCK
        if b_first == b_last:
            out[:] = self._rows(stream, b_first)[idx - b_first * _NOISE_BLOCK]
            return out
        blocks = idx // _NOISE_BLOCK
        for b in np.unique(blocks):
            sel = blocks == b
            out[sel] = self._rows(stream, int(b))[idx[sel] - int(b) * _NOISE_BLOCK]
        return out

    def _rows(self, stream: int, block: int) -> FloatArray:
        key = (stream, block)
        rows = self._blocks.get(key)
        if rows is None:
            if len(self._blocks) >= _NOISE_CACHE_BLOCKS:
                del self._blocks[next(iter(self._blocks))]  # oldest first (insertion order)
            rows = _noise_rows(self._seed, stream, block, self._columns)
            rows.flags.writeable = False
            self._blocks[key] = rows
        return rows


def _vee_skew(m: FloatArray) -> FloatArray:
    """Axis vector of the skew part of (N, 3, 3) matrices."""
    return 0.5 * np.stack(
        [m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1
    )


def _rotation_vector(m: FloatArray) -> FloatArray:
    """Axis x angle (rad) of (N, 3, 3) rotation matrices (angles below pi)."""
    cos_angle = np.clip(0.5 * (np.trace(m, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    angle = np.arccos(cos_angle)
    sin_angle = np.sin(angle)
    # angle / sin(angle), 1 + angle^2 / 6 near zero (where the skew part is the vector itself)
    k = np.where(sin_angle > 1e-6, angle / np.maximum(sin_angle, 1e-300), 1.0 + angle**2 / 6.0)
    return _vee_skew(m) * k[:, None]


def gyro_odr_hz(rate_hz: float) -> float:
    """The FXAS21002C output data rate the firmware's driver selects for a stream at rate_hz
    (compass_driver.c: the slowest of the part's 12.5-800 Hz ODRs at or above the rate, at most
    200 Hz)."""
    for odr_hz in GYRO_ODRS_HZ:
        if rate_hz <= odr_hz:
            return odr_hz
    return GYRO_ODRS_HZ[-1]


class Simulator:
    """The physics of one unit (scenario + board + place), evaluated at any sample times.

    `sample(t_s, index)` is pure: the same times and indices always give the same values.
    `index` keys the noise; `stream` separates independent consumers (e.g. the step counter's
    own accelerometer samples from the compass's)."""

    def __init__(
        self,
        scenario: str,
        *,
        seed: int = 0,
        location: Location = TAMPERE,
        noise_ut: float = 0.4,
        board: BoardDistortion | None = None,
        accel_noise_mps2: float = DEFAULT_ACCEL_NOISE_MPS2,
        gyro_noise_radps: float = DEFAULT_GYRO_NOISE_RADPS,
        connection_interval_s: float = 0.0075,
    ) -> None:
        if noise_ut < 0 or accel_noise_mps2 < 0 or gyro_noise_radps < 0:
            raise ValueError("noise levels must be >= 0")
        self.scenario_name = scenario
        self.scenario = make_scenario(scenario, seed)
        self.seed = seed
        self.location = location
        self.earth = earth_field(location)
        self.board = board if board is not None else BoardDistortion.for_unit(seed)
        self.noise_ut = noise_ut
        self.accel_noise_mps2 = accel_noise_mps2
        self.gyro_noise_radps = gyro_noise_radps
        self.connection_interval_s = connection_interval_s
        rng = np.random.default_rng([_STREAM_RADIO, seed])
        self.radio_phase_s = float(rng.uniform(0.0, connection_interval_s))
        self._earth_world = np.array(self.earth.vector_nwu_ut())
        self._noise = _NoiseCache(seed, _NOISE_COLUMNS)

    def sample(
        self,
        t_s: npt.ArrayLike,
        index: npt.ArrayLike,
        *,
        radio_active: npt.ArrayLike = False,
        stream: int = 0,
        rate_hz: float = 0.0,
        board_t_s: npt.ArrayLike | None = None,
    ) -> Recording:
        """Sensor values at times `t_s` (N,) with noise keyed by `index` (N,). radio_active
        (bool or (N,)) switches the radio interference on for those samples. board_t_s: the
        board's clock for a hard-iron step (N,), default t_s (a unit passes its own clock, which
        a change of motion does not restart)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        n = t.size
        sc = self.scenario
        h = _DIFF_STEP_S
        # one call per scenario function (its fixed cost dominates small requests); the
        # functions are element-wise in time, so this equals three separate calls
        if rate_hz > 0:
            # the gyroscope's output filter: the mean body rate over its last output period
            period_s = 1.0 / gyro_odr_hz(rate_hz)
            rots = sc.orientation(np.concatenate([t, t - period_s]))
            rot = rots[:n]
            omega = _rotation_vector(np.swapaxes(rots[n:], -1, -2) @ rot) / period_s
        else:
            rots = sc.orientation(np.concatenate([t, t - h, t + h]))
            rot = rots[:n]
            rel = np.swapaxes(rots[n : 2 * n], -1, -2) @ rots[2 * n :]
            omega = _vee_skew(rel) / (2.0 * h)
        ha = _ACCEL_STEP_S
        pos = sc.position_m(np.concatenate([t + ha, t, t - ha]))
        acc_world = (pos[:n] - 2.0 * pos[n : 2 * n] + pos[2 * n :]) / (
            ha * ha
        ) + sc.extra_accel_mps2(t)
        acc_world[:, 2] += STANDARD_GRAVITY_MPS2
        rot_t = np.swapaxes(rot, -1, -2)
        specific_force = np.einsum("nij,nj->ni", rot_t, acc_world)
        magnet_world, magnet_active = sc.magnet(t)
        field_dev = np.einsum("nij,nj->ni", rot_t, self._earth_world + magnet_world)

        radio = np.broadcast_to(np.asarray(radio_active, dtype=bool), (n,))
        if np.any(radio) and np.any(self.board.radio_interference_ut):
            duty = radio_duty(t, interval_s=self.connection_interval_s, phase_s=self.radio_phase_s)
            interference = np.where(radio, duty, 0.0)[:, None] * self.board.radio_interference_ut
        else:
            interference = np.zeros((n, 3))

        noise = self._noise.draw(_STREAM_SENSOR + 16 * stream, index)
        board_t = t if board_t_s is None else board_t_s
        mag = self.board.distort(field_dev, board_t) + interference + self.noise_ut * noise[:, 0:3]
        accel = self.board.accel_reading(specific_force) + self.accel_noise_mps2 * noise[:, 3:6]
        gyro = omega + self.board.gyro_bias_radps + self.gyro_noise_radps * noise[:, 6:9]

        heading, pitch, roll = euler_from_matrix(rot)
        truth = Truth(
            t_s=t,
            heading_deg=heading,
            roll_deg=roll,
            pitch_deg=pitch,
            field_ut=field_dev,
            board=self.board,
            interference_ut=interference,
            magnet_active=magnet_active,
            earth=self.earth,
            station=sc.station(t),
            steps=sc.steps(t),
            rotation=rot,
        )
        return Recording(
            t_s=t, accel_mps2=accel, gyro_radps=gyro, mag_ut=mag, truth=truth, rate_hz=rate_hz
        )


@dataclass(frozen=True, eq=False)
class SampleBlock:
    """One block of a SampleGrid: grid samples first_k .. first_k + len - 1.

    t_s: (N,) grid (clock) times; recording: the Simulator's output (its t_s and truth.t_s are
    scenario times); counts: to_counts() of it (gyro GYRO_NOT_MEASURED if the grid has none)."""

    first_k: int
    t_s: FloatArray
    recording: Recording
    counts: SensorCounts

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


class SampleGrid:
    """A Simulator sampled on a regular grid, computed in vectorised, cached blocks.

    Grid sample k (k >= 0) is at clock time `origin_s + k / rate_hz`, i.e. scenario time that
    minus `scenario_t0_s`, with noise index `index_origin + k` in noise stream `stream`. Blocks
    cover k in [b * block_samples, (b + 1) * block_samples), so a sample's value depends only
    on the grid and k, never on the order or grouping of the requests. The block last used is
    kept; a consumer walking k upwards computes each block once. Not thread-safe."""

    def __init__(
        self,
        simulator: Simulator,
        *,
        rate_hz: float,
        origin_s: float = 0.0,
        scenario_t0_s: float = 0.0,
        index_origin: int = 0,
        stream: int = 0,
        with_gyro: bool = True,
        block_samples: int | None = None,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        if index_origin < 0:
            raise ValueError("index_origin must be >= 0")
        if block_samples is None:
            block_samples = max(_GRID_MIN_SAMPLES, round(GRID_BLOCK_S * rate_hz))
        if block_samples < 1:
            raise ValueError("block_samples must be >= 1")
        self.simulator = simulator
        self.rate_hz = float(rate_hz)
        self.origin_s = float(origin_s)
        self.scenario_t0_s = float(scenario_t0_s)
        self.index_origin = int(index_origin)
        self.stream = stream
        self.with_gyro = with_gyro
        self.block_samples = int(block_samples)
        self.blocks_computed = 0
        self._block: SampleBlock | None = None

    def time_s(self, k: npt.ArrayLike) -> FloatArray:
        """Clock time of grid samples k."""
        return self.origin_s + np.asarray(k, dtype=np.int64) / self.rate_hz

    def at(self, k: int) -> tuple[SampleBlock, int]:
        """The block holding grid sample k and k's row in it."""
        if k < 0:
            raise ValueError("grid sample index must be >= 0")
        block = self._block
        if block is None or not 0 <= k - block.first_k < len(block):
            block = self.block(k // self.block_samples)
        return block, k - block.first_k

    def block(self, b: int) -> SampleBlock:
        """Block b (grid samples b * block_samples ...), computed unless it is the cached one."""
        first = b * self.block_samples
        cached = self._block
        if cached is not None and cached.first_k == first:
            return cached
        ks = first + np.arange(self.block_samples, dtype=np.int64)
        t = self.time_s(ks)
        rec = self.simulator.sample(
            t - self.scenario_t0_s,
            self.index_origin + ks,
            stream=self.stream,
            rate_hz=self.rate_hz,
            board_t_s=t,
        )
        counts = to_counts(rec.accel_mps2, rec.gyro_radps if self.with_gyro else None, rec.mag_ut)
        block = SampleBlock(first_k=first, t_s=t, recording=rec, counts=counts)
        self._block = block
        self.blocks_computed += 1
        return block


def simulate(
    scenario: str,
    *,
    rate_hz: float,
    duration_s: float,
    seed: int = 0,
    location: Location = TAMPERE,
    noise_ut: float = 0.4,
    board: BoardDistortion | None = None,
    radio_active: bool = False,
    accel_noise_mps2: float = DEFAULT_ACCEL_NOISE_MPS2,
    gyro_noise_radps: float = DEFAULT_GYRO_NOISE_RADPS,
    connection_interval_s: float = 0.0075,
    hard_iron_step: tuple[float, float] | None = None,
) -> Recording:
    """`duration_s` of `scenario` sampled at `rate_hz` (sample k at t = k / rate_hz).

    board None -> `BoardDistortion.for_unit(seed)`; hard_iron_step (UT, S): that board's hard
    iron changes by UT uT at S seconds along a direction drawn from the seed. The radio is off
    unless `radio_active` (then the board's interference pulses at `connection_interval_s`)."""
    if rate_hz <= 0 or duration_s < 0:
        raise ValueError("rate_hz must be > 0 and duration_s >= 0")
    n = round(duration_s * rate_hz)
    if hard_iron_step is not None:
        base = board if board is not None else BoardDistortion.for_unit(seed)
        board = base.with_hard_iron_step(hard_iron_step[0], hard_iron_step[1], seed)
    sim = Simulator(
        scenario,
        seed=seed,
        location=location,
        noise_ut=noise_ut,
        board=board,
        accel_noise_mps2=accel_noise_mps2,
        gyro_noise_radps=gyro_noise_radps,
        connection_interval_s=connection_interval_s,
    )
    index = np.arange(n, dtype=np.int64)
    return sim.sample(index / float(rate_hz), index, radio_active=radio_active, rate_hz=rate_hz)
