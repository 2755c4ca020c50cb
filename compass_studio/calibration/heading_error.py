"""How wrong the heading will be with a calibration: predicted from a fit's covariance, and the
true figure against a known board (QA on the emulator's ground truth).

Owns the orientation grid, `true_heading_error_deg()` and `predict()`. numpy only, pure, any
thread (the live calibrator's worker calls `predict` on every refit).

Orientations: 36 headings (every 10 deg) x roll and pitch in {-40, 0, 40} deg (324 poses).
Frames: the world is north-east-down, the Earth field ``F (cos I, 0, sin I)`` at inclination I;
a pose R (world from device) sees ``b = R^T F``. The heading is computed from the calibrated
field with the true tilt (a noise-free accelerometer), so its error in a pose is the azimuth of
``R Bc`` in the horizontal plane: ``atan2(east, north)`` of the calibrated field in the world.

True heading error of a calibration (V', W'^-1) of a board ``Br = W b + V``: the largest
``|error|`` over the grid, at the site's field and inclination.

Prediction (95 % confidence): the fit's parameter covariance (`model.FitUncertainty`, from the
Jacobian of the residuals) is propagated through the calibration to the heading error in every
pose by one finite difference per covariance direction (the map is smooth; a step of 1e-3 of a
standard deviation is linear to ~1e-6). The raw field of each pose is the one the fitted (or the
`reference`) ellipsoid predicts, so the fit's own field magnitude sets the scale. The worst and
the RMS heading error over the poses for parameter draws ``z`` from the covariance give their
distributions; their 95th percentiles are the predictions. The same is done for the corrected
field over 100 directions (uT): the partial-arc check.
- A fit judged against its own ellipsoid has no bias, so each figure is ``|z| h(z / |z|)``
  (homogeneous): over `DRAWS` fixed directions the radius is integrated exactly
  (`_radial_quantile`). The covariance's noise variance is estimated from the residuals, so
  ``|z|`` is the multivariate t's radius on the fit's residual dof (`_radius_table`; chi's for
  a known variance): 0.1 % wider at 45 s of 50 Hz, 0.6 % at 8 s, 1.8 % at 3 s. The plain
  95th percentile of 256 draws scattered by 3-3.5 % from fit to fit (and came out 0.3-1.2 % low
  on average); integrated, by 1-1.2 %, unbiased. Against 32,768 directions the fixed 256 came
  out 0.6 % high on average (-0.4 to +2.2 % over 12 fits of the validation's motions).
- With a `reference` (the richer fit, for a simpler model) the simpler model's own difference
  from it enters as a bias, and the figures are the plain percentiles of the `DRAWS` draws.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from compass_studio.calibration.coverage import fibonacci_sphere
from compass_studio.calibration.fits import FitError
from compass_studio.calibration.model import FitResult, FloatArray
from compass_studio.calibration.scatter import calibration_from

HEADINGS_DEG = np.arange(36) * 10.0
TILTS_DEG = (-40.0, 0.0, 40.0)
CONFIDENCE = 0.95
DRAWS = 256
_STEP = 1e-3
_FIELD_DIRECTIONS = fibonacci_sphere(100)
#: fixed standard normal draws (rows: covariance directions), so a prediction is reproducible
_Z = np.random.default_rng(20140601).standard_normal((10, DRAWS))


def _rotation(yaw: float, pitch: float, roll: float) -> FloatArray:
    cy, sy, cp, sp, cr, sr = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


POSES: FloatArray = np.array(
    [
        _rotation(math.radians(h), math.radians(p), math.radians(r))
        for h in HEADINGS_DEG
        for p in TILTS_DEG
        for r in TILTS_DEG
    ]
)


def device_fields(field_ut: float, inclination_deg: float) -> FloatArray:
    """The Earth field in the device frame of every pose (324 x 3, uT)."""
    inc = math.radians(inclination_deg)
    earth = field_ut * np.array([math.cos(inc), 0.0, math.sin(inc)])
    out: FloatArray = np.einsum("kji,j->ki", POSES, earth)
    return out


def heading_errors_deg(calibrated_ut: FloatArray) -> FloatArray:
    """Heading error (deg) of each pose's calibrated field (324 x 3, device frame)."""
    world = np.einsum("kij,kj->ki", POSES, calibrated_ut)
    out: FloatArray = np.degrees(np.arctan2(world[:, 1], world[:, 0]))
    return out


def _apply(offset: FloatArray, w_inv: FloatArray, raw: FloatArray) -> FloatArray:
    out: FloatArray = (raw - offset) @ w_inv.T
    return out


def true_heading_error_deg(
    offset_ut: object,
    soft_iron_inverse: object,
    *,
    hard_iron_ut: object,
    soft_iron: object,
    field_ut: float,
    inclination_deg: float,
) -> float:
    """The largest heading error over the poses of a calibration of the board ``W b + V``."""
    w_true = np.asarray(soft_iron, dtype=np.float64).reshape(3, 3)
    v_true = np.asarray(hard_iron_ut, dtype=np.float64).reshape(3)
    raw = device_fields(field_ut, inclination_deg) @ w_true.T + v_true
    offset = np.asarray(offset_ut, dtype=np.float64).reshape(3)
    w_inv = np.asarray(soft_iron_inverse, dtype=np.float64).reshape(3, 3)
    return float(np.max(np.abs(heading_errors_deg(_apply(offset, w_inv, raw)))))


@dataclass(frozen=True)
class HeadingPrediction:
    """95 % figures: worst and RMS heading error over the poses (deg), worst field error (uT)."""

    worst_deg: float
    rms_deg: float
    field_error_ut: float

    @classmethod
    def unknown(cls) -> HeadingPrediction:
        return cls(math.inf, math.inf, math.inf)


def _quantile(values: FloatArray, q: float) -> float:
    """np.quantile's default (linear) quantile, without its first-call import of numpy.ma
    (tens of ms of every short CLI run)."""
    ordered = np.sort(values)
    position = q * (len(ordered) - 1)
    lo = math.floor(position)
    hi = min(lo + 1, len(ordered) - 1)
    return float(ordered[lo] + (ordered[hi] - ordered[lo]) * (position - lo))


@functools.lru_cache(maxsize=16)
def _radius_table(dof: int, residual_dof: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The distribution of a draw's radius, tabulated on 0-40: (x, density, P(radius <= x)).

    With the noise variance known (`residual_dof` inf) the radius of a standard normal draw in
    `dof` dimensions is chi distributed. A fit estimates it from its residuals (``residual_dof``
    = samples - parameters), so the parameter error over the estimated covariance is the
    multivariate t's: ``radius^2 / dof`` is F(dof, residual_dof) distributed, a heavier tail
    that matters for short recordings. Beyond 40 the CDF is 1 to 1e-9 once residual_dof >= 10
    (the fits' minimum sample counts keep it above 20)."""
    x = np.linspace(0.0, 40.0, 40001)
    log_x = np.log(np.maximum(x, 1e-300))
    if math.isinf(residual_dof):
        log_density = (dof - 1) * log_x - 0.5 * x * x
    else:
        nu = max(float(residual_dof), 1.0)
        log_density = (dof - 1) * log_x - 0.5 * (dof + nu) * np.log1p(x * x / nu)
    density = np.exp(log_density - log_density.max())
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]))])
    norm = cdf[-1] * (x[1] - x[0])
    return x, density / norm, cdf / cdf[-1]


def _rounded_dof(residual_dof: float) -> float:
    """`residual_dof` to 2 significant digits above 100 (the radius's distribution changes by
    under 1e-4 there), so the live calibrator's refits share a few tables."""
    if math.isinf(residual_dof) or residual_dof < 100.0:
        return residual_dof
    step = 10.0 ** (math.floor(math.log10(residual_dof)) - 1)
    return round(residual_dof / step) * step


def _radial_quantile(
    unit_values: FloatArray, dof: int, q: float, residual_dof: float = math.inf
) -> float:
    """The q-quantile of ``r h`` with ``h`` uniform over `unit_values` (a figure at unit radius,
    one per direction) and ``r`` the radius of `_radius_table` (chi for a known covariance):
    the t with ``mean P(r <= t / h) = q``, bracketed by the radius quantile times the smallest
    and largest h and found by Newton steps (bisection where a step would leave the bracket)."""
    x, density, cdf = _radius_table(dof, _rounded_dof(residual_dof))
    h = np.maximum(unit_values, 1e-300)
    x_q = float(np.interp(q, cdf, x))
    lo, hi = x_q * float(h.min()), x_q * float(h.max())
    t = x_q * float(np.mean(h))
    for _ in range(60):
        share = float(np.mean(np.interp(t / h, x, cdf))) - q
        if abs(share) < 1e-9 or hi - lo <= 1e-12 * hi:
            break
        if share < 0.0:
            lo = t
        else:
            hi = t
        slope = float(np.mean(np.interp(t / h, x, density) / h))
        step = t - share / slope if slope > 0.0 else -1.0
        t = step if lo < step < hi else 0.5 * (lo + hi)
    return t


def predict(
    fit: FitResult, inclination_deg: float, *, reference: FitResult | None = None
) -> HeadingPrediction:
    """The heading error `fit` is predicted to leave (see the module docstring)."""
    unc = fit.uncertainty
    if unc is None:
        return HeadingPrediction.unknown()
    ref = reference if reference is not None else fit
    w_ref = np.linalg.inv(ref.soft_iron_inverse_matrix)
    raw_pose = device_fields(ref.field_ut, inclination_deg) @ w_ref.T + ref.offset
    truth_dir = _FIELD_DIRECTIONS * ref.field_ut
    raw_dir = truth_dir @ w_ref.T + ref.offset
    offset, w_inv = fit.offset, fit.soft_iron_inverse_matrix
    h0 = heading_errors_deg(_apply(offset, w_inv, raw_pose))
    c0 = _apply(offset, w_inv, raw_dir)
    rows = unc.perturbations
    g_h = np.empty((len(h0), len(rows)))
    g_f = np.empty((len(raw_dir), 3, len(rows)))
    for k, row in enumerate(rows):
        try:
            v_k, w_k, _ = calibration_from(unc, unc.parameters + _STEP * row)
        except (FitError, np.linalg.LinAlgError):
            return HeadingPrediction.unknown()
        dh = heading_errors_deg(_apply(v_k, w_k, raw_pose)) - h0
        g_h[:, k] = (dh + 180.0) % 360.0 - 180.0
        g_f[:, :, k] = _apply(v_k, w_k, raw_dir) - c0
    g_h /= _STEP
    g_f /= _STEP
    z = _Z[: len(rows)]
    q = CONFIDENCE
    if reference is None:  # no bias: integrate the radius, the draws give the directions
        dof = len(rows)
        nu = unc.residual_dof
        unit = z / np.linalg.norm(z, axis=0)
        along = g_h @ unit  # poses x directions
        field = g_f @ unit  # field directions x 3 x directions
        field_worst = np.sqrt(np.max(np.einsum("dcn,dcn->dn", field, field), axis=0))
        result = HeadingPrediction(
            worst_deg=_radial_quantile(np.max(np.abs(along), axis=0), dof, q, nu),
            rms_deg=_radial_quantile(np.sqrt(np.mean(along * along, axis=0)), dof, q, nu),
            field_error_ut=_radial_quantile(field_worst, dof, q, nu),
        )
    else:
        errors = h0[:, None] + g_h @ z  # poses x draws
        worst = np.max(np.abs(errors), axis=0)
        rms = np.sqrt(np.mean(errors * errors, axis=0))
        field = (c0 - truth_dir)[:, :, None] + g_f @ z  # directions x 3 x draws
        field_worst = np.sqrt(np.max(np.einsum("dcn,dcn->dn", field, field), axis=0))
        result = HeadingPrediction(
            worst_deg=_quantile(worst, q),
            rms_deg=_quantile(rms, q),
            field_error_ut=_quantile(field_worst, q),
        )
    if not all(math.isfinite(x) for x in (result.worst_deg, result.field_error_ut)):
        return HeadingPrediction.unknown()
    return result
