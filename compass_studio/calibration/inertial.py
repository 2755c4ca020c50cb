"""Accelerometer and gyroscope calibration from the still holds of a recording.

Owns `find_holds()` (with `window_is_still()` and `face_of()`, which a live view uses to
judge stillness and the face by the same rules), `calibrate_accel()` with
`AccelCalibration`, `calibrate_gyro()` with `GyroCalibration`, and `normal_gravity_mps2()` (a
site's gravity). numpy only, pure, any
thread (the CLI's main thread, or a worker).

Models (units in every name):
- accelerometer: ``true = S (raw - b)`` with the bias ``b`` (m/s^2) and a symmetric scale and
  cross-axis matrix ``S``; ``|true| = g`` when the unit is still (9.80665 m/s^2 unless a site's
  gravity is given);
- gyroscope: ``true rate = reading - bias`` (rad/s), with the noise (standard deviation per
  axis) measured while still.

Holds: the recording is cut into windows of `window_s`; a window is still when every
accelerometer axis varies by less than `accel_std_mps2` and, where the gyroscope was recorded,
its rate stays below `gyro_radps` (after the window's median is taken away, so the bias that is
being measured does not hide a hold); neighbouring still windows merge into a hold, and holds of
at least `min_hold_s` count. A recording of six faces, each held a few seconds with moves in
between (the six-position procedure), is enough for both sensors; slow free rotation with
pauses works too.

Accelerometer fit: the still samples lie on the ellipsoid ``|S (a - b)| = g``, so the same
all-sample algebraic fit as the magnetometer's (`scatter.fit_scatter`) solves it: 10
parameters (bias, symmetric S) when the holds point in at least `FULL_MODEL_MIN_DIRECTIONS`
distinct directions (more than 20 deg apart), else 7 (bias and a diagonal S) from the six faces,
else nothing (refused). ``S = W^-1 g / B`` from the fit's ``W^-1`` (det 1) and radius ``B``.
`positions_seen` counts the faces that had a hold; a face is named by the device axis pointing
up in it (`+Z`: lying flat, face up; `-Z`: upside down).

Verdicts: accelerometer GOOD when all six faces were seen and the holds' RMS of ``|S (a - b)| -
g`` is at most 0.02 m/s^2 (0.1 deg of tilt), ACCEPTABLE at most 0.05 m/s^2 (0.3 deg), POOR
above, REFUSED below six faces for the 7-parameter model or when the fit fails (six faces fix
the 7-parameter model exactly, so there its RMS only shows how still each hold was; free
rotation with pauses over-determines it and the RMS becomes a real check); gyroscope GOOD
with at least 5 s still, ACCEPTABLE from 2 s, POOR from 0.5 s, REFUSED below.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.fits import FitError
from compass_studio.calibration.model import FitModel, FloatArray, Verdict
from compass_studio.calibration.scatter import fit_scatter, scatter_of
from protocol import STANDARD_GRAVITY_MPS2

#: distinct hold directions (> 20 deg apart) before the cross-axis terms are fitted
FULL_MODEL_MIN_DIRECTIONS = 12
#: the faces, named by the axis along the specific force (the axis that points up)
FACES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
_FACES = FACES
#: `find_holds()`'s defaults: the window judged still or not (s), the largest accelerometer
#: standard deviation (m/s^2) and gyroscope rate (rad/s) of a still window, the shortest hold (s)
HOLD_WINDOW_S = 0.5
HOLD_ACCEL_STD_MPS2 = 0.05
HOLD_GYRO_RADPS = 0.05
MIN_HOLD_S = 1.0


@dataclass(frozen=True)
class Hold:
    """One still stretch: sample indices [start, stop) and its times (s)."""

    start: int
    stop: int
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def find_holds(
    t_s: npt.ArrayLike,
    accel_mps2: npt.ArrayLike,
    gyro_radps: npt.ArrayLike | None = None,
    *,
    window_s: float = HOLD_WINDOW_S,
    accel_std_mps2: float = HOLD_ACCEL_STD_MPS2,
    gyro_radps_max: float = HOLD_GYRO_RADPS,
    min_hold_s: float = MIN_HOLD_S,
) -> list[Hold]:
    """The still stretches of a recording (see the module docstring)."""
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3)
    g = None if gyro_radps is None else np.asarray(gyro_radps, dtype=np.float64).reshape(-1, 3)
    if len(t) != len(a) or (g is not None and len(g) != len(t)):
        raise ValueError("t_s, accel_mps2 and gyro_radps must have the same number of rows")
    if len(t) < 2:
        return []
    edges = np.searchsorted(t, np.arange(t[0], t[-1] + window_s, window_s))
    edges = np.unique(np.append(edges, len(t)))
    still: list[tuple[int, int]] = []
    for lo, hi in itertools.pairwise(edges):
        if hi - lo >= 3 and _window_still(
            a[lo:hi], None if g is None else g[lo:hi], accel_std_mps2, gyro_radps_max
        ):
            still.append((int(lo), int(hi)))
    holds: list[Hold] = []
    for lo, hi in still:
        if holds and holds[-1].stop == lo:
            last = holds.pop()
            lo = last.start
        holds.append(Hold(lo, hi, float(t[lo]), float(t[hi - 1])))
    return [h for h in holds if h.duration_s >= min_hold_s]


def window_is_still(
    accel_mps2: npt.ArrayLike,
    gyro_radps: npt.ArrayLike | None = None,
    *,
    accel_std_mps2: float = HOLD_ACCEL_STD_MPS2,
    gyro_radps_max: float = HOLD_GYRO_RADPS,
) -> bool:
    """Whether one window of samples is still by `find_holds()`'s rule (gyro None or NaN rows:
    by the accelerometer alone)."""
    a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3)
    g = None if gyro_radps is None else np.asarray(gyro_radps, dtype=np.float64).reshape(-1, 3)
    return len(a) > 0 and _window_still(a, g, accel_std_mps2, gyro_radps_max)


def face_of(accel_mps2: npt.ArrayLike) -> str:
    """The face (one of `FACES`) a still unit reading `accel_mps2` (a mean, m/s^2) lies on."""
    return _face(np.asarray(accel_mps2, dtype=np.float64).reshape(3))


def _window_still(
    a: FloatArray, g: FloatArray | None, accel_std_mps2: float, gyro_radps_max: float
) -> bool:
    ok_a = np.all(np.isfinite(a)) and bool(np.all(a.std(axis=0) < accel_std_mps2))
    if not ok_a:
        return False
    if g is None or not np.all(np.isfinite(g)):
        return True
    rate = np.linalg.norm(g - np.median(g, axis=0), axis=1)
    return bool(np.all(rate < gyro_radps_max))


@dataclass(frozen=True)
class AccelCalibration:
    """``true = scale (raw - bias)``: `bias_mps2` [3], `scale` symmetric 3 x 3."""

    verdict: Verdict
    bias_mps2: tuple[float, float, float]
    scale: tuple[tuple[float, float, float], ...]
    rms_mps2: float
    positions_seen: int
    faces: tuple[str, ...]
    holds: int
    model: int  # 10: full symmetric scale; 7: diagonal; 0: none
    reasons: tuple[str, ...] = ()

    def apply(self, accel_mps2: npt.ArrayLike) -> FloatArray:
        raw = np.asarray(accel_mps2, dtype=np.float64)
        out: FloatArray = (raw - np.array(self.bias_mps2)) @ np.array(self.scale).T
        return out


@dataclass(frozen=True)
class GyroCalibration:
    """``true rate = reading - bias_radps``; `noise_radps`: std per axis while still."""

    verdict: Verdict
    bias_radps: tuple[float, float, float]
    noise_radps: tuple[float, float, float]
    still_s: float
    reasons: tuple[str, ...] = ()


def _vec(v: npt.ArrayLike) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _face(direction: FloatArray) -> str:
    """The face's name: the device axis most nearly along the specific force (pointing up)."""
    axis = int(np.argmax(np.abs(direction)))
    return ("+" if direction[axis] > 0 else "-") + "XYZ"[axis]


def _distinct_directions(means: FloatArray, min_deg: float = 20.0) -> int:
    kept: list[FloatArray] = []
    cos_min = math.cos(math.radians(min_deg))
    for m in means / np.linalg.norm(means, axis=1, keepdims=True):
        if all(float(m @ k) < cos_min for k in kept):
            kept.append(m)
    return len(kept)


def normal_gravity_mps2(lat_deg: float, alt_km: float = 0.0) -> float:
    """Gravity at a latitude and height: WGS-84's normal gravity (Somigliana) less the free-air
    gradient, 3.086e-6 s^-2 per metre; within 0.01 % of the real value almost everywhere."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / math.sqrt(1.0 - 0.00669437999013 * s2)
    return g0 - 3.086e-6 * 1000.0 * alt_km


def calibrate_accel(
    t_s: npt.ArrayLike,
    accel_mps2: npt.ArrayLike,
    gyro_radps: npt.ArrayLike | None = None,
    *,
    gravity_mps2: float = STANDARD_GRAVITY_MPS2,
    holds: list[Hold] | None = None,
) -> AccelCalibration:
    """Bias, scale and cross-axis terms from the holds of a recording; never raises for bad
    data (the verdict and `reasons` say what is wrong)."""
    a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3)
    found = holds if holds is not None else find_holds(t_s, a, gyro_radps)
    means = np.array([a[h.start : h.stop].mean(axis=0) for h in found]).reshape(-1, 3)
    faces = tuple(f for f in _FACES if f in {_face(m) for m in means})
    still = np.concatenate([a[h.start : h.stop] for h in found]) if found else np.zeros((0, 3))
    directions = _distinct_directions(means) if len(means) else 0
    model = FitModel.ELLIPSOID if directions >= FULL_MODEL_MIN_DIRECTIONS else FitModel.DIAGONAL
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def refused(why: str) -> AccelCalibration:
        return AccelCalibration(
            Verdict.REFUSED,
            (0.0, 0.0, 0.0),
            identity,
            math.nan,
            len(faces),
            faces,
            len(found),
            0,
            (why,),
        )

    if model is FitModel.DIAGONAL and len(faces) < 6:
        missing = ", ".join(f for f in _FACES if f not in faces)
        return refused(
            f"{len(faces)} of 6 faces held still (missing {missing or 'none'}): hold the unit "
            "still for a few seconds with each of those axes pointing up"
        )
    try:
        result = fit_scatter(scatter_of(still), model)
    except FitError as exc:
        return refused(f"fit failed: {exc}")
    scale = result.soft_iron_inverse_matrix * (gravity_mps2 / result.field_ut)
    bias = result.offset
    rms = float(
        np.sqrt(np.mean((np.linalg.norm((means - bias) @ scale.T, axis=1) - gravity_mps2) ** 2))
    )
    verdict = Verdict.POOR
    reasons: list[str] = []
    if len(faces) == 6 and rms <= 0.02:
        verdict = Verdict.GOOD
    elif rms <= 0.05 and (len(faces) == 6 or model is FitModel.ELLIPSOID):
        verdict = Verdict.ACCEPTABLE
    if rms > 0.02:
        reasons.append(f"holds' RMS of |g| {rms:.3f} m/s^2: hold the unit stiller")
    if len(faces) < 6:
        reasons.append(f"{len(faces)} of 6 faces held still")
    return AccelCalibration(
        verdict,
        _vec(bias),
        (_vec(scale[0]), _vec(scale[1]), _vec(scale[2])),
        rms,
        len(faces),
        faces,
        len(found),
        int(model),
        tuple(reasons),
    )


def calibrate_gyro(
    t_s: npt.ArrayLike,
    accel_mps2: npt.ArrayLike,
    gyro_radps: npt.ArrayLike,
    *,
    holds: list[Hold] | None = None,
) -> GyroCalibration:
    """Bias and noise of the gyroscope over the still stretches of a recording."""
    g = np.asarray(gyro_radps, dtype=np.float64).reshape(-1, 3)
    found = holds if holds is not None else find_holds(t_s, accel_mps2, g)
    still_s = float(sum(h.duration_s for h in found))
    if not found or still_s < 0.5:
        return GyroCalibration(
            Verdict.REFUSED,
            (0.0, 0.0, 0.0),
            (math.nan, math.nan, math.nan),
            still_s,
            ("no still stretch of 0.5 s or more: put the unit down and keep it still",),
        )
    rows = np.concatenate([g[h.start : h.stop] for h in found])
    rows = rows[np.all(np.isfinite(rows), axis=1)]
    bias = rows.mean(axis=0)
    # noise around each hold's own mean (the Earth's rotation and any drift stay out of it)
    centred = np.concatenate(
        [g[h.start : h.stop] - g[h.start : h.stop].mean(axis=0) for h in found]
    )
    noise = centred.std(axis=0)
    reasons: tuple[str, ...] = ()
    if still_s >= 5.0:
        verdict = Verdict.GOOD
    elif still_s >= 2.0:
        verdict, reasons = Verdict.ACCEPTABLE, (f"only {still_s:.1f} s still (5 s for good)",)
    else:
        verdict, reasons = Verdict.POOR, (f"only {still_s:.1f} s still (2 s for acceptable)",)
    return GyroCalibration(verdict, _vec(bias), _vec(noise), still_s, reasons)
