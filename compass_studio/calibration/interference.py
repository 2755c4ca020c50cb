"""Interference inspection for QA: |B| and dip against the expected values, flagged segments,
and the spectrum of |B| so a periodic source (the unit's own radio) stands out.

Owns `inspect_interference()`, `InterferenceReport` and `Segment`. Pure numpy/scipy, any
thread (for a live stream, call it on a recent window from a worker).

Per sample: the calibrated field ``Bc = W^-1 (Br - V)``, its magnitude and, where the unit is
still, the dip angle (angle of the field below the horizontal, from gravity). Both are smoothed
with a running median (`smooth_s`, 0.2 s) so single noisy samples are not flagged. A sample is
flagged when |B| deviates from the expected intensity by more than `field_tolerance_ut`
(FIELD_TOLERANCE_UT, 2 uT; the Oloni noise is ~0.35 uT per axis) or the dip by more than
`dip_tolerance_deg` (DIP_TOLERANCE_DEG, 3 deg). Flagged runs closer than `merge_gap_s` merge;
runs shorter than `min_duration_s` are dropped. Expected values: the arguments, else the
calibration's field B and the recording's median dip.

"Still" (the accelerometer then measures gravity alone, so the dip is meaningful): over
`still_window_s` (0.3 s) around the sample |a| stays within `still_band_mps2` (0.15 m/s^2) and
within `still_tolerance_mps2` (0.5 m/s^2) of 1 g, and, where the recording has gyroscope rates,
the rotation rate stays below `still_gyro_dps` (5 deg/s). A hand-held motion keeps |a| near 1 g
at moments (an acceleration across gravity barely changes |a|) while it tilts the measured
"down" by several degrees: the window band and the gyroscope rule those moments out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy import signal
from scipy.ndimage import maximum_filter1d, median_filter, minimum_filter1d

from compass_studio.calibration.model import FloatArray, readonly
from protocol import STANDARD_GRAVITY_MPS2

BoolArray = npt.NDArray[np.bool_]

#: |B| further than this from the expected intensity is interference (uT), in the studio and in
#: `inspect` alike. The contract is for external fields of 3 uT or more; 2 uT leaves room for
#: a field at an angle to the Earth's (only its projection changes |B|) while the flagged time
#: stays inside such events (a 1.5 uT limit also flags the weak tails of a passing magnet:
#: measured on magnet-approach, 80 % against 93 % of flagged time inside the events).
FIELD_TOLERANCE_UT = 2.0
#: dip further than this from the expected inclination is interference (deg)
DIP_TOLERANCE_DEG = 3.0


@dataclass(frozen=True)
class Segment:
    """A stretch of interference: times of its first and last flagged sample (s)."""

    start_s: float
    end_s: float
    max_field_deviation_ut: float
    max_dip_deviation_deg: float | None

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True, eq=False)
class InterferenceReport:
    """Per-sample figures (read-only arrays), flagged segments and the |B| spectrum."""

    t_s: FloatArray
    field_ut: FloatArray  # |Bc| per sample
    dip_deg: FloatArray  # NaN where the unit was accelerating (dip not measurable)
    expected_field_ut: float
    expected_dip_deg: float | None
    field_deviation_ut: FloatArray  # smoothed |B| - expected
    dip_deviation_deg: FloatArray  # smoothed dip - expected (NaN where not measurable)
    flagged: BoolArray
    segments: tuple[Segment, ...]
    spectrum_hz: FloatArray
    spectrum_power: FloatArray  # power spectral density of |B|, uT^2/Hz
    peak_frequency_hz: float | None

    @property
    def flagged_fraction(self) -> float:
        return float(self.flagged.mean()) if len(self.flagged) else 0.0


class CalibrationLike(Protocol):
    """A `FitResult`, a protocol `Calibration` or a `CalibrationFile`."""

    @property
    def offset_ut(self) -> Sequence[float]: ...

    @property
    def soft_iron_inverse(self) -> Sequence[Sequence[float]]: ...

    @property
    def field_ut(self) -> float: ...


def _rotation_from(
    calibration: CalibrationLike | None,
) -> tuple[FloatArray, FloatArray, float | None]:
    if calibration is None:
        return np.zeros(3), np.eye(3), None
    offset = np.asarray(calibration.offset_ut, dtype=np.float64).reshape(3)
    w = np.asarray(calibration.soft_iron_inverse, dtype=np.float64).reshape(3, 3)
    return offset, w, float(calibration.field_ut)


def inspect_interference(
    t_s: npt.ArrayLike,
    mag_ut: npt.ArrayLike,
    accel_mps2: npt.ArrayLike | None = None,
    *,
    gyro_radps: npt.ArrayLike | None = None,
    calibration: CalibrationLike | None = None,
    expected_field_ut: float | None = None,
    expected_inclination_deg: float | None = None,
    field_tolerance_ut: float = FIELD_TOLERANCE_UT,
    dip_tolerance_deg: float = DIP_TOLERANCE_DEG,
    smooth_s: float = 0.2,
    merge_gap_s: float = 0.5,
    min_duration_s: float = 0.2,
    still_tolerance_mps2: float = 0.5,
    still_band_mps2: float = 0.15,
    still_window_s: float = 0.3,
    still_gyro_dps: float = 5.0,
) -> InterferenceReport:
    """Inspect a recording (t_s (N,), raw mag (N, 3) uT, accel (N, 3) m/s^2 or None, gyro
    (N, 3) rad/s or None; NaN gyro rows = not measured, judged by the accelerometer alone).

    `calibration`: anything with `offset_ut`, `soft_iron_inverse` (and `field_ut`), e.g. a
    `FitResult` or a protocol `Calibration`; None means the samples are already calibrated.
    """
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    raw = np.asarray(mag_ut, dtype=np.float64).reshape(-1, 3)
    n = len(t)
    if raw.shape[0] != n:
        raise ValueError(f"{n} times but {raw.shape[0]} magnetometer samples")
    offset, w_inv, cal_field = _rotation_from(calibration)
    bc = (raw - offset) @ w_inv.T
    field = np.linalg.norm(bc, axis=1)
    dt_s = float(np.median(np.diff(t))) if n > 1 else 1.0
    rate_hz = 1.0 / dt_s if dt_s > 0 else 1.0
    window = max(1, round(smooth_s * rate_hz) | 1)

    dip = np.full(n, np.nan)
    if accel_mps2 is not None:
        a = np.asarray(accel_mps2, dtype=np.float64).reshape(n, 3)
        a_norm = np.linalg.norm(a, axis=1)
        gyro = None if gyro_radps is None else np.asarray(gyro_radps, dtype=np.float64)
        still = _still(
            a_norm,
            None if gyro is None else gyro.reshape(n, 3),
            window=max(1, round(still_window_s * rate_hz) | 1),
            tolerance_mps2=still_tolerance_mps2,
            band_mps2=still_band_mps2,
            gyro_dps=still_gyro_dps,
        )
        down = -a / np.where(a_norm > 0, a_norm, 1.0)[:, None]
        s = np.sum(bc * down, axis=1) / np.where(field > 0, field, 1.0)
        dip = np.where(still, np.degrees(np.arcsin(np.clip(s, -1.0, 1.0))), np.nan)

    expected_b = (
        expected_field_ut
        if expected_field_ut is not None
        else (cal_field if cal_field is not None else float(np.median(field)) if n else 0.0)
    )
    dip_ok = np.isfinite(dip)
    expected_dip = (
        expected_inclination_deg
        if expected_inclination_deg is not None
        else (float(np.median(dip[dip_ok])) if dip_ok.any() else None)
    )
    field_dev = (median_filter(field, size=window, mode="nearest") if n else field) - expected_b
    dip_dev = np.full(n, np.nan)
    if expected_dip is not None and dip_ok.any():
        filled = np.where(dip_ok, dip, expected_dip)
        dip_dev = np.where(
            dip_ok, median_filter(filled, size=window, mode="nearest") - expected_dip, np.nan
        )
    flagged = np.abs(field_dev) > field_tolerance_ut
    flagged |= np.nan_to_num(np.abs(dip_dev), nan=0.0) > dip_tolerance_deg
    segments = _segments(t, flagged, field_dev, dip_dev, merge_gap_s, min_duration_s)
    keep = np.zeros(n, dtype=bool)
    for seg in segments:
        keep |= (t >= seg.start_s) & (t <= seg.end_s)
    freqs, power, peak = _spectrum(field, rate_hz)
    return InterferenceReport(
        t_s=readonly(t),
        field_ut=readonly(field),
        dip_deg=readonly(dip),
        expected_field_ut=float(expected_b),
        expected_dip_deg=expected_dip,
        field_deviation_ut=readonly(field_dev),
        dip_deviation_deg=readonly(dip_dev),
        flagged=_readonly_bool(keep),
        segments=segments,
        spectrum_hz=readonly(freqs),
        spectrum_power=readonly(power),
        peak_frequency_hz=peak,
    )


def _still(
    a_norm: FloatArray,
    gyro_radps: FloatArray | None,
    *,
    window: int,
    tolerance_mps2: float,
    band_mps2: float,
    gyro_dps: float,
) -> BoolArray:
    """Samples where the unit is still (see the module docstring), over `window` samples."""
    if a_norm.size == 0:
        return np.zeros(0, dtype=bool)
    hi = maximum_filter1d(a_norm, size=window, mode="nearest")
    lo = minimum_filter1d(a_norm, size=window, mode="nearest")
    near_g = maximum_filter1d(np.abs(a_norm - STANDARD_GRAVITY_MPS2), size=window, mode="nearest")
    still: BoolArray = (near_g < tolerance_mps2) & (hi - lo < band_mps2)
    if gyro_radps is not None:
        rate_dps = np.degrees(np.linalg.norm(gyro_radps, axis=1))
        measured = np.isfinite(rate_dps)
        turning = maximum_filter1d(np.where(measured, rate_dps, 0.0), size=window, mode="nearest")
        still &= turning < gyro_dps
    return still


def _readonly_bool(a: BoolArray) -> BoolArray:
    out = np.array(a, dtype=bool)
    out.setflags(write=False)
    return out


def _segments(
    t: FloatArray,
    flagged: BoolArray,
    field_dev: FloatArray,
    dip_dev: FloatArray,
    merge_gap_s: float,
    min_duration_s: float,
) -> tuple[Segment, ...]:
    if not flagged.any():
        return ()
    edges = np.diff(np.concatenate([[0], flagged.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    runs: list[list[int]] = []
    for s_idx, e_idx in zip(starts.tolist(), ends.tolist(), strict=True):
        if runs and t[s_idx] - t[runs[-1][1]] <= merge_gap_s:
            runs[-1][1] = e_idx
        else:
            runs.append([s_idx, e_idx])
    out = []
    for s, e in runs:
        if t[e] - t[s] < min_duration_s:
            continue
        dips = dip_dev[s : e + 1]
        finite = dips[np.isfinite(dips)]
        out.append(
            Segment(
                start_s=float(t[s]),
                end_s=float(t[e]),
                max_field_deviation_ut=float(np.max(np.abs(field_dev[s : e + 1]))),
                max_dip_deviation_deg=float(np.max(np.abs(finite))) if finite.size else None,
            )
        )
    return tuple(out)


def _spectrum(field: FloatArray, rate_hz: float) -> tuple[FloatArray, FloatArray, float | None]:
    n = len(field)
    if n < 16:
        return np.zeros(0), np.zeros(0), None
    freqs, power = signal.welch(
        field - field.mean(), fs=rate_hz, nperseg=min(256, n), detrend="linear"
    )
    freqs = np.asarray(freqs, dtype=np.float64)
    power = np.asarray(power, dtype=np.float64)
    usable = freqs > 0.0
    if not usable.any():
        return freqs, power, None
    peak = float(freqs[usable][int(np.argmax(power[usable]))])
    return freqs, power, peak


class InterferenceMonitor:
    """Interference inspection of a live stream: keeps the last `window_s` of samples in
    preallocated arrays (bounded memory) and inspects them on demand.

    `feed()` runs on the caller's thread (cheap copies); `report()` does the numerics, so call
    it from a worker (or the CLI) a few times a second, not per packet. Not thread-safe by itself:
    feed and report from one thread, or guard them with the caller's lock.
    """

    def __init__(self, window_s: float = 10.0, rate_hz: float = 200.0) -> None:
        self.capacity = max(16, round(window_s * rate_hz))
        self._t = np.zeros(self.capacity)
        self._mag = np.zeros((self.capacity, 3))
        self._accel = np.full((self.capacity, 3), np.nan)
        self._count = 0
        self._head = 0  # next write position

    def __len__(self) -> int:
        return self._count

    def feed(
        self, t_s: npt.ArrayLike, mag_ut: npt.ArrayLike, accel_mps2: npt.ArrayLike | None = None
    ) -> None:
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)[-self.capacity :]
        m = np.asarray(mag_ut, dtype=np.float64).reshape(-1, 3)[-self.capacity :]
        a = (
            np.full((len(t), 3), np.nan)
            if accel_mps2 is None
            else np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3)[-self.capacity :]
        )
        idx = (self._head + np.arange(len(t))) % self.capacity
        self._t[idx], self._mag[idx], self._accel[idx] = t, m, a
        self._head = int((self._head + len(t)) % self.capacity)
        self._count = min(self.capacity, self._count + len(t))

    def report(self, **kwargs: Any) -> InterferenceReport:
        """`inspect_interference` over the window (same keyword arguments)."""
        order = (self._head - self._count + np.arange(self._count)) % self.capacity
        accel = self._accel[order]
        has_accel = bool(np.isfinite(accel).all()) and self._count > 0
        return inspect_interference(
            self._t[order],
            self._mag[order],
            accel if has_accel else None,
            **kwargs,
        )
