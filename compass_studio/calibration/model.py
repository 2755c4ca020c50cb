"""Result types of the calibration engine: immutable, Qt-free, safe to hand between threads.

Owns the calibration model and the objects every other calibration module returns:

- The model, stated once: raw field ``Br = W Bc + V`` and calibrated field
  ``Bc = W^-1 (Br - V)``, with ``V`` the hard-iron offset in uT, ``W^-1`` the soft-iron inverse
  (symmetric, unit determinant, dimensionless) and ``B = |Bc|`` the field magnitude in uT,
  carried separately. 4 parameters: V and B (W^-1 = I); 7: diagonal W^-1; 10: full symmetric W^-1.
- `FitResult` (one fit), `CoverageReport`, `Reason`, `QualityReport` (gates and verdict).

Everything here is a frozen dataclass (numpy arrays are stored read-only), so a snapshot made on
a worker thread can be read from the GUI thread or the asyncio loop without locks.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from protocol import Calibration

FloatArray = npt.NDArray[np.float64]
Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]

IDENTITY3: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class FitModel(enum.IntEnum):
    """Number of parameters of a fit (the protocol's calibration ``model`` byte uses the same)."""

    HARD_IRON = 4  # V and B
    DIAGONAL = 7  # V, diagonal W^-1, B
    ELLIPSOID = 10  # V, symmetric W^-1, B


class Verdict(enum.Enum):
    """The grade a technician sees. Only GOOD and ACCEPTABLE fits may be written to a unit."""

    GOOD = "good"
    ACCEPTABLE = "acceptable"
    POOR = "poor"
    REFUSED = "refused"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.GOOD, Verdict.ACCEPTABLE)


def readonly(array: npt.ArrayLike) -> FloatArray:
    """A float64 copy of `array` that cannot be written to."""
    out = np.array(array, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def as_vector3(values: npt.ArrayLike) -> Vector3:
    a = np.asarray(values, dtype=np.float64).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def as_matrix3(values: npt.ArrayLike) -> Matrix3:
    a = np.asarray(values, dtype=np.float64).reshape(3, 3)
    return (as_vector3(a[0]), as_vector3(a[1]), as_vector3(a[2]))


@dataclass(frozen=True, eq=False)
class FitUncertainty:
    """A fit's parameters and their covariance (``Cov = perturbations^T perturbations``), in the
    centred and scaled coordinates ``u = (Br - centre_ut) / scale_ut`` the fit was solved in.

    4 parameters: ``beta`` of ``|u|^2 = [u, 1] beta``; 7 and 10: the quadric's coefficients
    (`scatter.calibration_from` turns either into V, W^-1 and B)."""

    model: FitModel
    parameters: FloatArray
    perturbations: FloatArray  # (k, len(parameters)): one 1-sigma direction per row
    centre_ut: Vector3
    scale_ut: float
    #: the residuals' degrees of freedom (samples - parameters) the noise variance was estimated
    #: with; inf: the covariance is known, not estimated
    residual_dof: float = math.inf


@dataclass(frozen=True, eq=False)
class FitResult:
    """One magnetometer fit: ``Bc = W^-1 (Br - V)``, ``|Bc| = field_ut``.

    `fit_error_pct` follows NXP's definitions (4 parameters: ``100 sqrt(E/M) / (2 B^2)``;
    7 and 10: ``50 sqrt(lambda_min / M) / B^2``, computed on the centred and scaled data);
    `rms_residual_ut` is the RMS of ``|Bc| - B`` over the fitted samples, in uT.
    `calibrated_ut` holds the fitted samples after correction (M x 3, read-only).
    """

    model: FitModel
    offset_ut: Vector3
    soft_iron_inverse: Matrix3
    field_ut: float
    fit_error_pct: float
    rms_residual_ut: float
    sample_count: int
    calibrated_ut: FloatArray = field(repr=False)
    #: parameter covariance (fits of the scatter matrix); None for `fits.fit`'s results
    uncertainty: FitUncertainty | None = field(default=None, repr=False)

    @property
    def offset(self) -> FloatArray:
        """V as a (3,) array, uT."""
        return np.array(self.offset_ut, dtype=np.float64)

    @property
    def soft_iron_inverse_matrix(self) -> FloatArray:
        """W^-1 as a (3, 3) array."""
        return np.array(self.soft_iron_inverse, dtype=np.float64)

    def apply(self, mag_ut: npt.ArrayLike) -> FloatArray:
        """Calibrate raw samples (N x 3 or 3,) in uT: ``W^-1 (Br - V)``."""
        raw = np.asarray(mag_ut, dtype=np.float64)
        return (raw - self.offset) @ self.soft_iron_inverse_matrix.T

    def to_protocol(self) -> Calibration:
        """The `compass_calibration` value for this fit (raises protocol's ProtocolError if the
        unit would refuse it, e.g. a field outside 10-90 uT)."""
        return calibration_message(
            self.model, self.offset_ut, self.soft_iron_inverse, self.field_ut, self.fit_error_pct
        )


def calibration_message(
    model: int,
    offset_ut: Vector3,
    soft_iron_inverse: Matrix3,
    field_ut: float,
    fit_error_pct: float,
) -> Calibration:
    """A protocol `Calibration`, with W^-1 made exactly what the model byte promises (identity
    for 4 parameters, zero off-diagonals for 7) and the fit error clipped to 0-100 %."""
    w = np.array(soft_iron_inverse, dtype=np.float64)
    if model == FitModel.HARD_IRON:
        w = np.eye(3)
    elif model == FitModel.DIAGONAL:
        w = np.diag(np.diag(w))
    w = (w + w.T) / 2.0
    return Calibration(
        model=int(model),
        offset_ut=as_vector3(offset_ut),
        soft_iron_inverse=as_matrix3(w),
        field_ut=float(field_ut),
        fit_error_pct=float(min(max(fit_error_pct, 0.0), 100.0)),
    )


@dataclass(frozen=True)
class Reason:
    """Why a verdict is not GOOD, in words: `code` for programs, `message` and `hint` for people."""

    code: str
    message: str
    hint: str
    refuses: bool = False  # True: this reason alone makes the verdict REFUSED


@dataclass(frozen=True, eq=False)
class CoverageReport:
    """How well the calibrated field directions cover the sphere (MotionCal-style measures).

    `gaps_pct`: MotionCal's weighting over the regions (empty 1.0, one point 0.2, two 0.01).
    `region_counts[i]`: kept samples in region i; `empty_regions`: indices with no sample;
    `region_centres`: unit vectors (device frame) of the region centres, for the GUI.
    `variance_pct`: std(|Bc|) / mean(|Bc|); `wobble_pct`: length of the mean of the region
    centroids relative to the radius (0 for a well-covered sphere).
    `hint`: which way to turn the unit to fill the largest gap, or "" when nothing is missing.
    """

    gaps_pct: float
    region_counts: tuple[int, ...]
    empty_regions: tuple[int, ...]
    region_centres: FloatArray = field(repr=False)
    variance_pct: float = 0.0
    wobble_pct: float = 0.0
    hint: str = ""

    @property
    def covered_pct(self) -> float:
        n = len(self.region_counts)
        return 100.0 * (n - len(self.empty_regions)) / n if n else 0.0


@dataclass(frozen=True)
class QualityFigures:
    """Every figure the gates look at (None = not measurable with the data given)."""

    sample_count: int
    gaps_pct: float
    variance_pct: float
    wobble_pct: float
    fit_error_pct: float
    rms_residual_ut: float
    field_ut: float
    expected_field_ut: float | None = None
    field_deviation_pct: float | None = None
    dip_deg: float | None = None
    expected_inclination_deg: float | None = None
    dip_std_deg: float | None = None
    soft_iron_diagonal_min: float = 1.0
    soft_iron_diagonal_max: float = 1.0
    soft_iron_offdiagonal_max: float = 0.0
    saturated_fraction: float = 0.0
    saturated_axes: tuple[str, ...] = ()
    #: heading error this calibration is predicted to leave (95 % confidence, deg): the worst
    #: over orientations, and the RMS over them (heading_error.py); None: not predictable
    predicted_heading_error_deg: float | None = None
    predicted_heading_rms_deg: float | None = None
    #: the same for the corrected field over every direction (uT), the partial-arc check
    predicted_field_error_ut: float | None = None
    #: the inclination the prediction assumed (the model's, else the measured dip)
    prediction_inclination_deg: float | None = None
    #: every sample the fit used (the kept set behind `sample_count` is for coverage and views)
    samples_fitted: int = 0


#: The QualityFigures kept with a calibration (a calibration file's "quality", a record's
#: columns), besides `sample_count`; NaN / None is stored as "not measured".
RECORDED_FIGURES: tuple[str, ...] = (
    "gaps_pct",
    "variance_pct",
    "wobble_pct",
    "fit_error_pct",
    "rms_residual_ut",
    "field_ut",
    "expected_field_ut",
    "field_deviation_pct",
    "dip_deg",
    "expected_inclination_deg",
    "dip_std_deg",
    "saturated_fraction",
    "predicted_heading_error_deg",
    "predicted_heading_rms_deg",
)


@dataclass(frozen=True)
class QualityReport:
    """The verdict on one fit, with the figures behind it, the reasons and the hints."""

    verdict: Verdict
    fit: FitResult | None
    coverage: CoverageReport | None
    figures: QualityFigures
    reasons: tuple[Reason, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.verdict.accepted and self.fit is not None

    @property
    def hints(self) -> tuple[str, ...]:
        seen: list[str] = []
        for reason in self.reasons:
            if reason.hint and reason.hint not in seen:
                seen.append(reason.hint)
        return tuple(seen)

    def summary(self) -> str:
        """One line for logs and the CLI (figures that could not be measured are left out)."""
        f = self.figures
        parts = [f"model {self.fit.model.value if self.fit else '-'}"]
        for label, value, unit, digits in (
            ("predicted heading error", f.predicted_heading_error_deg, "deg", 2),
            ("gaps", f.gaps_pct, "%", 1),
            ("variance", f.variance_pct, "%", 2),
            ("wobble", f.wobble_pct, "%", 2),
            ("fit error", f.fit_error_pct, "%", 2),
            ("RMS", f.rms_residual_ut, "uT", 2),
            ("B", f.field_ut, "uT", 1),
            ("dip", f.dip_deg, "deg", 1),
        ):
            if value is not None and math.isfinite(value):
                parts.append(f"{label} {value:.{digits}f} {unit}")
        text = f"{self.verdict.value}: " + ", ".join(parts)
        if self.reasons:
            text += "; " + "; ".join(r.message for r in self.reasons)
        return text
