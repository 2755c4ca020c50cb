"""All-sample fits in one pass: an accumulated scatter matrix, and the fits solved from it.

Owns `ScatterAccumulator` (fed on ONE thread, the caller's), `Scatter` (its immutable copy, safe
to hand to a worker thread) and `fit_scatter()` (the 4-, 7- and 10-parameter algebraic fits of
``Bc = W^-1 (Br - V)`` with their parameter covariance). numpy only; pure apart from the
accumulator.

Why a scatter matrix: the algebraic fits of `fits.py` only need ``D^T D``, the 10 x 10 sum of
``m(u) m(u)^T`` over the samples, with ``m(u) = [x^2, y^2, z^2, 2xy, 2xz, 2yz, x, y, z, 1]``.
Adding a sample costs a rank-one update (and one to the third moments the covariance
weighs the noise with, and one to the lag sum of consecutive samples, below), memory stays
1,200 numbers whatever the length of the recording, and every sample ever fed counts (the
sample selection is for the live view only).

Centring and scaling (prior-art notes: unscaled algebraic fits are measurably worse): samples are
accumulated in fixed reference coordinates ``u = (Br - r) / 50 uT`` (r: the first sample fed);
at solve time the matrix is carried exactly to the data's own centre and RMS scale
``u' = (u - c) / s`` by the linear map of the monomials, ``m(s u' + c) = T m(u')``,
``S' = T^-1 S T^-T`` (no sample is revisited).

Noise bias (7 and 10 parameters): sensor noise ``n`` (variance ``s^2`` per axis) enters the
monomials squared, so the accumulated matrix is on average ``S_true + s^2 N`` with
``N = sum grad m grad m^T + h m^T + m h^T`` (``h = [1, 1, 1, 0, ...]``, from
``E[(x + n)^2] = x^2 + s^2``), and its smallest eigenvector is biased: about 0.13 deg of
heading at 1 uT on a 45 s figure-eight, half the fit's spread, and more samples do not shrink
it. ``N`` needs only sums that ``S`` already holds (`fits.noise_matrix`), so the fit removes
it: ``s^2`` is the smallest generalised eigenvalue of ``S p = s^2 N p`` (the "hyper" algebraic
fit, Kanatani's renormalisation) and ``p`` the smallest eigenvector of ``M = S - s^2 N``.

Covariance (first order, from the Jacobian ``D`` of the algebraic residuals ``e = D p``):
- 7 and 10 parameters, ``p`` the unit eigenvector of the smallest eigenvalue of ``M``:
  ``Cov(p) = sigma2 M^- (sum w m m^T) M^-`` (``M^-``: the inverse of ``M`` off ``p``, the
  noise-free matrix, whose eigenvalues are smaller than ``S``'s);
- 4 parameters (linear least squares ``|u|^2 = [u, 1] beta``):
  ``Cov(beta) = sigma2 (X^T X)^-1 (sum w x x^T) (X^T X)^-1``, ``x = [u, 1]``.
The residual of a sample is ``n . grad f(u)`` to first order (``f = p . m``), so its variance
is ``sigma2 w(u)`` with ``w = |grad f|^2``, larger where the ellipsoid's gradient is: the
weights are a quadratic in u (``w = q . m(u)``), so ``sum w m m^T`` is the third moment tensor
``sum m (x) m (x) m`` (kept beside ``S``, 1000 numbers) contracted with ``q``. Equal weights
(``s2 M^- S M^-``) put the 95 % heading error up to 1.2 % low on short recordings. The noise
variance: ``sigma2 = s2 / mean(w)`` with the residual variance ``s2 = p^T S p / (N - dof)``.
Correlated noise: a sensor that filters internally gives consecutive samples correlated noise,
and along a slow motion (the monomials change little from sample to sample) it adds up
coherently: AR(1) noise with lag-1 correlation rho has ``(1 + rho) / (1 - rho)`` times the
parameter variance white noise has (3x at 0.5). rho is measured from the residuals,
``p^T L p / p^T S p`` with the lag sum ``L = sum m(u_k) m(u_k-1)^T`` (`correlation_factor`),
and ``sigma2`` scaled by that factor; the residual dof (`FitUncertainty.residual_dof`, for the
prediction's t quantile) shrink by it. On white noise the estimate scatters by ``1 / sqrt(N)``
about 0 and a negative one is held at 0, so the factor averages about ``1 + 0.8 / sqrt(N)``:
the prediction 2 % higher on a 10 s figure-eight at 50 Hz, 1 % at 45 s.
Each is stored as perturbation rows ``P`` (``Cov = P^T P``, one row per independent direction)
in a `FitUncertainty`, which `heading_error.predict` propagates to the heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.fits import (
    _DIAGONAL_INDEX,
    _QUAD,
    _QUAD_FACTOR,
    FitError,
    _quadric_parts,
    _quadric_solution,
    noise_matrix,
    noise_variance,
)
from compass_studio.calibration.model import (
    FitModel,
    FitResult,
    FitUncertainty,
    FloatArray,
    as_matrix3,
    as_vector3,
    readonly,
)

#: scale of the reference coordinates the sums are kept in (about one Earth field)
REFERENCE_SCALE_UT = 50.0
#: fewest samples each model is solved with
MIN_SAMPLES: dict[FitModel, int] = {
    FitModel.HARD_IRON: 4,
    FitModel.DIAGONAL: 7,
    FitModel.ELLIPSOID: 10,
}


def monomials(u: FloatArray) -> FloatArray:
    """``m(u)`` for each row of `u` (N x 3): N x 10, in the order of `fits._design_matrix`."""
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    return np.column_stack(
        [x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, x, y, z, np.ones(len(u))]
    )


def monomial_map(centre: FloatArray, scale: float) -> FloatArray:
    """T with ``m(scale * u + centre) = T m(u)`` for every u (10 x 10)."""
    t = np.zeros((10, 10))
    for k, ((i, j), f) in enumerate(zip(_QUAD, _QUAD_FACTOR, strict=True)):
        t[k, k] = scale * scale
        t[k, 6 + i] += f * scale * centre[j]
        t[k, 6 + j] += f * scale * centre[i]
        t[k, 9] = f * centre[i] * centre[j]
    for i in range(3):
        t[6 + i, 6 + i] = scale
        t[6 + i, 9] = centre[i]
    t[9, 9] = 1.0
    return t


def _third_moments(m: FloatArray) -> FloatArray:
    """``sum m (x) m (x) m`` over the rows of `m` (N x 10), in blocks (bounded memory)."""
    out = np.zeros((10, 10, 10))
    for k in range(0, len(m), _MOMENT_BLOCK_ROWS):
        block = m[k : k + _MOMENT_BLOCK_ROWS]
        pairs = (block[:, :, None] * block[:, None, :]).reshape(len(block), 100)
        # einsum, not a matrix product: this shape starts OpenBLAS's threads, which on a busy
        # machine took 200-360 ms a block instead of 2
        out += np.einsum("ni,nj->ij", block, pairs).reshape(10, 10, 10)
    return out


_MOMENT_BLOCK_ROWS = 4096


@dataclass(frozen=True, eq=False)
class Scatter:
    """The sums behind every fit: ``sum m(u) m(u)^T`` and ``sum m (x) m (x) m`` in reference
    coordinates, and the lag sum ``sum m(u_k) m(u_k-1)^T`` of consecutive samples (read-only;
    None: the samples' order is unknown)."""

    reference_ut: FloatArray  # (3,) r
    matrix: FloatArray  # (10, 10)
    count: int
    moments3: FloatArray  # (10, 10, 10)
    lag_matrix: FloatArray | None = None  # (10, 10)

    def normalised(self) -> tuple[FloatArray, float, FloatArray]:
        """(centre uT, RMS scale uT, S' = sum m(u') m(u')^T with u' = (Br - centre) / scale)."""
        centre_ut, scale_ut, s_norm, _ = self.normalised_moments()
        return centre_ut, scale_ut, s_norm

    def normalised_moments(self) -> tuple[FloatArray, float, FloatArray, FloatArray]:
        """`normalised()` and the third moments in the same coordinates."""
        centre_ut, scale_ut, s_norm, t3, _ = self.normalised_sums()
        return centre_ut, scale_ut, s_norm, t3

    def normalised_sums(
        self,
    ) -> tuple[FloatArray, float, FloatArray, FloatArray, FloatArray | None]:
        """`normalised_moments()` and the lag sum's symmetric part in the same coordinates."""
        s, n = self.matrix, self.count
        if n < 2:
            raise FitError(f"{n} samples: nothing to fit yet")
        c = s[6:9, 9] / n
        var = float((s[0, 9] + s[1, 9] + s[2, 9]) / n - c @ c)
        if not math.isfinite(var) or var <= 1e-18:
            raise FitError("all samples are (nearly) the same point: rotate the unit")
        scale = math.sqrt(var)
        t_inv = np.linalg.inv(monomial_map(c, scale))
        s_norm = t_inv @ s @ t_inv.T
        s_norm = (s_norm + s_norm.T) / 2.0
        t3 = np.tensordot(t_inv, self.moments3, axes=(1, 0))
        t3 = np.tensordot(t3, t_inv, axes=(1, 1)).transpose(0, 2, 1)
        t3 = np.tensordot(t3, t_inv, axes=(2, 1))
        lag = None
        if self.lag_matrix is not None:
            lag = t_inv @ self.lag_matrix @ t_inv.T
            lag = (lag + lag.T) / 2.0
        centre_ut = self.reference_ut + REFERENCE_SCALE_UT * c
        return centre_ut, REFERENCE_SCALE_UT * scale, s_norm, t3, lag


class ScatterAccumulator:
    """Adds raw samples to the scatter matrix. One thread (the caller's); `snapshot()` copies."""

    def __init__(self) -> None:
        self._reference: FloatArray | None = None
        self._matrix = np.zeros((10, 10))
        self._moments3 = np.zeros((10, 10, 10))
        self._lag = np.zeros((10, 10))
        self._last: FloatArray | None = None  # the last sample's monomials
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def reset(self) -> None:
        self._reference = None
        self._matrix = np.zeros((10, 10))
        self._moments3 = np.zeros((10, 10, 10))
        self._lag = np.zeros((10, 10))
        self._last = None
        self._count = 0

    def add(self, mag_ut: npt.ArrayLike) -> int:
        """Add raw samples (N x 3 uT, in the order they were measured, each call continuing the
        last; non-finite rows are skipped); returns how many counted."""
        raw = np.asarray(mag_ut, dtype=np.float64).reshape(-1, 3)
        raw = raw[np.all(np.isfinite(raw), axis=1)]
        if len(raw) == 0:
            return 0
        if self._reference is None:
            self._reference = raw[0].copy()
        m = monomials((raw - self._reference) / REFERENCE_SCALE_UT)
        self._matrix += m.T @ m
        self._moments3 += _third_moments(m)
        self._lag += m[1:].T @ m[:-1]
        if self._last is not None:
            self._lag += np.outer(m[0], self._last)
        self._last = m[-1].copy()
        self._count += len(raw)
        return len(raw)

    def snapshot(self) -> Scatter:
        ref = self._reference if self._reference is not None else np.zeros(3)
        return Scatter(
            readonly(ref),
            readonly(self._matrix),
            self._count,
            readonly(self._moments3),
            readonly(self._lag),
        )


def scatter_of(mag_ut: npt.ArrayLike) -> Scatter:
    """The scatter of a whole array of raw samples (N x 3 uT)."""
    acc = ScatterAccumulator()
    acc.add(mag_ut)
    return acc.snapshot()


def calibration_from(
    unc: FitUncertainty, parameters: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """(V uT, W^-1 with det 1, B uT) of a parameter vector of `unc`'s model and coordinates."""
    if unc.model is FitModel.HARD_IRON:
        v_u = parameters[:3] / 2.0
        b2 = float(parameters[3] + v_u @ v_u)
        if not b2 > 0.0:
            raise FitError("hard-iron fit found no sphere (negative radius): rotate the unit more")
        m_u = np.eye(3) / math.sqrt(b2)
    else:
        v_u, m_u = _quadric_solution(parameters, unc.model is FitModel.DIAGONAL)
    det = float(np.linalg.det(m_u))
    if not det > 0.0 or not math.isfinite(det):
        raise FitError("degenerate fit (soft-iron determinant not positive)")
    b_u = det ** (-1.0 / 3.0)
    w_inv = m_u * b_u
    w_inv = (w_inv + w_inv.T) / 2.0
    centre = np.asarray(unc.centre_ut, dtype=np.float64)
    return centre + unc.scale_ut * v_u, w_inv, unc.scale_ut * b_u


def fit_scatter(
    scatter: Scatter, model: FitModel | int, view_ut: npt.ArrayLike | None = None
) -> FitResult:
    """Fit every sample behind `scatter` with the model; `view_ut` (M x 3 raw samples, e.g. the
    selector's) are corrected into the result's `calibrated_ut` for coverage and plots."""
    fit_model = FitModel(int(model))
    if scatter.count < MIN_SAMPLES[fit_model]:
        raise FitError(
            f"{scatter.count} samples: this model needs at least {MIN_SAMPLES[fit_model]}"
        )
    centre, scale, s, t3, lag = scatter.normalised_sums()
    n = scatter.count
    if fit_model is FitModel.HARD_IRON:
        params, rows, fit_error_pct, rel_rms, factor = _sphere(s, t3, n, lag)
    else:
        params, rows, fit_error_pct, rel_rms, factor = _quadric(s, t3, n, fit_model, lag)
    unc = FitUncertainty(
        model=fit_model,
        parameters=readonly(params),
        perturbations=readonly(rows),
        centre_ut=as_vector3(centre),
        scale_ut=scale,
        residual_dof=float(max(n / factor - len(rows), 1.0)),
    )
    offset, w_inv, field_ut = calibration_from(unc, params)
    if not (math.isfinite(field_ut) and np.all(np.isfinite(offset))):
        raise FitError("fit diverged (non-finite result)")
    view = np.zeros((0, 3)) if view_ut is None else np.asarray(view_ut, float).reshape(-1, 3)
    return FitResult(
        model=fit_model,
        offset_ut=as_vector3(offset),
        soft_iron_inverse=as_matrix3(w_inv),
        field_ut=float(field_ut),
        fit_error_pct=fit_error_pct,
        rms_residual_ut=float(field_ut * rel_rms),
        sample_count=n,
        calibrated_ut=readonly((view - offset) @ w_inv.T),
        uncertainty=unc,
    )


def _weight_coefficients(p: FloatArray) -> FloatArray:
    """q with ``|grad f(u)|^2 = q . m(u)`` for the quadric ``f = p . m`` (10 coefficients)."""
    a = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    b = p[6:9]
    quad = 4.0 * a @ a
    return np.array(
        [
            quad[0, 0],
            quad[1, 1],
            quad[2, 2],
            quad[0, 1],
            quad[0, 2],
            quad[1, 2],
            *(4.0 * a @ b),
            float(b @ b),
        ]
    )


def _weighted(
    s: FloatArray, t3: FloatArray, p_full: FloatArray, n: int
) -> tuple[FloatArray, float]:
    """(``sum w m m^T``, mean w) for the residual weights ``w = |grad (p_full . m)|^2``."""
    q = _weight_coefficients(p_full)
    weighted = np.tensordot(q, t3, axes=(0, 0))
    mean_w = float(q @ s[:, 9]) / n
    if not (math.isfinite(mean_w) and mean_w > 0.0):
        raise FitError("the samples do not determine an ellipsoid: rotate the unit more")
    return (weighted + weighted.T) / 2.0, mean_w


def correlation_factor(
    s: FloatArray, lag: FloatArray | None, p_full: FloatArray, n: int, dof: int
) -> float:
    """How much consecutive residuals' correlation inflates the parameters' variance: the
    long-run variance factor ``(1 + rho) / (1 - rho)`` of AR(1) noise, rho the residuals' lag-1
    correlation ``p^T L p / p^T S p`` (a slow motion's monomials change little from sample to
    sample, so the sums behind the fit add correlated noise coherently: its effective sample
    count is ``n / factor``). Fitted residuals are anticorrelated by about ``-dof / (n - dof)``
    even for white noise, which is added back; rho is held at 0 and above (noise filtered
    inside a sensor is positively correlated, so a negative estimate is taken as white noise,
    not as a licence to shrink the covariance) and below 0.95. 1 where the order is unknown."""
    if lag is None:
        return 1.0
    rss = float(p_full @ s @ p_full)
    if not (math.isfinite(rss) and rss > 0.0):
        return 1.0
    rho = float(p_full @ lag @ p_full) / rss + dof / max(n - dof, 1)
    rho = min(max(rho, 0.0), _MAX_LAG_CORRELATION) if math.isfinite(rho) else 0.0
    return (1.0 + rho) / (1.0 - rho)


_MAX_LAG_CORRELATION = 0.95


def _sphere(
    s: FloatArray, t3: FloatArray, n: int, lag: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, float, float, float]:
    """|u|^2 = [u, 1] beta by the normal equations; rows of the covariance of beta; the
    variance's correlation factor."""
    xtx = s[6:10, 6:10]
    xty = s[6:10, 0] + s[6:10, 1] + s[6:10, 2]
    yty = float(s[0:3, 0:3].sum())
    try:
        beta = np.linalg.solve(xtx, xty)
        xtx_inv = np.linalg.inv(xtx)
    except np.linalg.LinAlgError:
        raise FitError("the samples do not span a sphere: rotate the unit more") from None
    rss = max(float(yty - 2.0 * beta @ xty + beta @ xtx @ beta), 0.0)
    v = beta[:3] / 2.0
    b2 = float(beta[3] + v @ v)
    if not b2 > 0.0:
        raise FitError("hard-iron fit found no sphere (negative radius): rotate the unit more")
    # |u|^2 - [u, 1] beta as a quadric, for the residual weights and their correlation
    p_full = np.array([1, 1, 1, 0, 0, 0, *(-beta)], float)
    factor = correlation_factor(s, lag, p_full, n, 4)
    s2 = factor * rss / max(n - 4, 1)
    weighted, mean_w = _weighted(s, t3, p_full, n)
    cov = (s2 / mean_w) * (xtx_inv @ weighted[6:10, 6:10] @ xtx_inv)
    values, vectors = np.linalg.eigh((cov + cov.T) / 2.0)
    rows = (vectors * np.sqrt(np.clip(values, 0.0, None))).T
    fit_error_pct = 100.0 * math.sqrt(rss / n) / (2.0 * b2)
    rel_rms = math.sqrt(rss / n) / (2.0 * b2)
    return np.asarray(beta, dtype=np.float64), rows, fit_error_pct, rel_rms, factor


def _quadric(
    s: FloatArray, t3: FloatArray, n: int, model: FitModel, lag: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, float, float, float]:
    """Smallest eigenvector of S' (or its diagonal-model block); rows of the covariance of p;
    the variance's correlation factor."""
    diagonal = model is FitModel.DIAGONAL
    index = np.ix_(_DIAGONAL_INDEX, _DIAGONAL_INDEX)
    sub = s[index] if diagonal else s
    noise = noise_matrix(s)
    noise = noise[index] if diagonal else noise
    m = sub - noise_variance(sub, noise) * noise
    values, vectors = np.linalg.eigh((m + m.T) / 2.0)
    p = vectors[:, 0]
    lam0 = max(float(p @ sub @ p), 0.0)  # the residuals' sum of squares
    dof = len(p) - 1
    gaps = values[1:] - values[0]
    if not np.all(gaps > 0.0):
        raise FitError("the samples do not determine an ellipsoid: rotate the unit more")
    others = vectors[:, 1:] / gaps  # M^- = others @ vectors[:, 1:].T
    p_full = np.zeros(10)
    p_full[_DIAGONAL_INDEX if diagonal else slice(None)] = p
    factor = correlation_factor(s, lag, p_full, n, dof)
    s2 = factor * lam0 / max(n - dof, 1)
    weighted, mean_w = _weighted(s, t3, p_full, n)
    weighted = weighted[index] if diagonal else weighted
    # Cov(p) in the basis of the other eigenvectors
    cov_small = (s2 / mean_w) * (others.T @ weighted @ others)
    w, q = np.linalg.eigh((cov_small + cov_small.T) / 2.0)
    rows = (vectors[:, 1:] @ (q * np.sqrt(np.clip(w, 0.0, None)))).T
    v_u, m_u = _quadric_solution(p, diagonal)
    a, _, c = _quadric_parts(p, diagonal)
    k = abs(float(v_u @ a @ v_u - c))  # p.m(u) = k [(u - v)^T (a / k) (u - v) - 1]
    b_u = float(np.linalg.det(m_u)) ** (-1.0 / 3.0)
    fit_error_pct = 50.0 * math.sqrt(lam0 / n) / (b_u * b_u)
    rel_rms = math.sqrt(lam0 / n) / (2.0 * k)  # radial residual ~ half the relative one
    return p, rows, fit_error_pct, rel_rms, factor
