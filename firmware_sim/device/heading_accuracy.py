"""Heading accuracy against the emulator's truth, and how the firmware follows a hard-iron step.

Owns the scoring of headings (`heading_error_deg`: wrapped, a sample without a valid heading
counts as INVALID_ERROR_DEG; `windowed_rms`) and the change contract (`recovery_of`,
`recovery`): on 50 Hz sphere-covering motion (figure-eight) with the board's hard iron stepping
mid-run, the heading's level before the step (its RMS over the LEVEL_S before it), the limit
max(1.5 x, +1 deg) the 10 s heading RMS must come back within, and when it is back for good.
Also `accel_tilt_error_deg`: the firmware's accelerometer tilt error on still tilted poses,
with or without an inertial calibration. Used by the tests, `firmware_sim/c/measure_change.py`,
`scripts/bench_heading.py` and `scripts/benchmarks.py`. Pure numpy plus the firmware module
through ctypes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from firmware_sim.device.native import FirmwareCompass
from firmware_sim.world.board import BoardDistortion
from firmware_sim.world.physics import simulate

FloatArray = npt.NDArray[np.float64]

WINDOW_S = 10.0
#: the level before a step is the RMS over this long before it, not one 10 s window: the fused
#: heading's 10 s RMS on a figure-eight wanders between about 1.3 and 3.3 deg with no change at
#: all, and a limit set from its luckiest window failed seeds 0 and 5 on runs without a step
LEVEL_S = 40.0
INVALID_ERROR_DEG = 180.0  # a sample without a valid heading counts as the worst error


@dataclass(frozen=True)
class Recovery:
    before_rms_deg: float  # the heading RMS over the LEVEL_S before the step
    limit_deg: float  # max(1.5 x before, before + 1)
    recovered_after_s: float  # first time after the step from which every 10 s RMS is within
    worst_rms_after_deg: float  # the largest 10 s RMS after the step


def heading_error_deg(heading_deg: FloatArray, truth_deg: FloatArray) -> FloatArray:
    """Wrapped error per sample; a sample without a heading (NaN) counts INVALID_ERROR_DEG."""
    err = np.abs((heading_deg - truth_deg + 180.0) % 360.0 - 180.0)
    return np.asarray(np.where(np.isfinite(err), err, INVALID_ERROR_DEG))


def windowed_rms(err_deg: FloatArray, rate_hz: float) -> FloatArray:
    """RMS over the WINDOW_S ending at each sample (NaN before a full window)."""
    n = round(WINDOW_S * rate_hz)
    c = np.concatenate([[0.0], np.cumsum(err_deg * err_deg)])
    out = np.full(err_deg.shape, np.nan)
    out[n - 1 :] = np.sqrt((c[n:] - c[:-n]) / n)
    return out


def recovery_of(t_s: FloatArray, err_deg: FloatArray, rate_hz: float, step_s: float) -> Recovery:
    """The contract's figures from per-sample errors: the level before the step (the RMS over
    the LEVEL_S before it, or since the start if shorter), and the first time after which every
    10 s window ending later is within the limit."""
    rms = windowed_rms(err_deg, rate_hz)
    i_step = int(np.searchsorted(t_s, step_s))
    i_level = int(np.searchsorted(t_s, step_s - LEVEL_S))
    before = float(np.sqrt(np.mean(err_deg[i_level:i_step] ** 2)))
    limit = max(1.5 * before, before + 1.0)
    after = rms[i_step:]
    bad = np.flatnonzero(~(after <= limit))
    if bad.size == 0:
        back = 0.0
    elif bad[-1] == after.size - 1:
        back = math.inf
    else:
        back = float(t_s[i_step + bad[-1] + 1] - step_s)
    return Recovery(before, limit, back, float(np.nanmax(after)))


def recovery(
    *,
    seed: int,
    step_ut: float = 9.0,
    step_s: float = 60.0,
    duration_s: float = 150.0,
    rate_hz: int = 50,
    tilt: str = "gyro",
    scenario: str = "figure-eight",
    stored: bool = False,
) -> Recovery:
    """Replay `scenario` with the board's hard iron stepping by step_ut at step_s through the
    firmware (with the gyroscope unless tilt is accel); stored=True first writes the board's
    true calibration (from before the step)."""
    rec = simulate(
        scenario, rate_hz=rate_hz, duration_s=duration_s, seed=seed, noise_ut=0.35,
        hard_iron_step=(step_ut, step_s),
    )  # fmt: skip
    counts = rec.counts()
    fw = FirmwareCompass(rate_hz=rate_hz, filter_on=True, tilt=tilt)
    if stored:
        board = rec.truth.board
        fw.set_stored_calibration(board.hard_iron_ut, board.soft_iron_inverse)
    out = fw.update_batch(counts.mag, counts.accel, None if tilt == "accel" else counts.gyro)
    err = heading_error_deg(out.heading_deg, rec.truth.heading_deg)
    return recovery_of(rec.t_s, err, rate_hz, step_s)


def accel_tilt_error_deg(
    board: BoardDistortion,
    bias_mps2: npt.ArrayLike | None = None,
    scale: npt.ArrayLike | None = None,
    *,
    seed: int = 1,
) -> float:
    """The firmware's accelerometer tilt (filter off) on the turntable's still poses tilted 0,
    20 and 40 deg, on `board`, with the inertial calibration (bias_mps2, scale) applied when
    given: the median of the larger of |roll| and |pitch| error, deg."""
    rec = simulate("turntable", rate_hz=50.0, duration_s=30.0, seed=seed, board=board,
                   noise_ut=0.35)  # fmt: skip
    counts = rec.counts()
    compass = FirmwareCompass(rate_hz=50, filter_on=False, tilt="accel")
    if bias_mps2 is not None:
        compass.set_inertial_calibration(bias_mps2, scale)
    out = compass.update_batch(counts.mag, counts.accel)
    roll = np.abs(out.roll_deg - rec.truth.roll_deg)
    pitch = np.abs(out.pitch_deg - rec.truth.pitch_deg)
    return float(np.median(np.maximum(roll, pitch)))
