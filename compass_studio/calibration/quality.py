"""Quality gates and the verdict: good / acceptable / poor / refused, with reasons and hints.

Owns `Gates` (every threshold), `Prediction` and `assess()`, which turns a fit, its predicted
heading error, its coverage and the samples behind it into a `QualityReport`. Pure functions
(the live calibrator runs them on its worker thread).

Order of judgement:
1. refusals, whatever the prediction says: too few distinct samples, a partial arc (the full
   model's predicted field error above `refuse_field_uncertainty_ut` at 95 %: the data do not
   pin the ellipsoid down), the fit failed, field outside 10-90 uT, field more than 30 % from
   the World Magnetic Model (location given), dip angle far from the model's inclination (or,
   without a location, varying between poses), soft-iron diagonal outside 0.2-5 or an
   off-diagonal of 1 or more, saturation in more than 1 % of the samples, and, as a last safety
   net only, coverage gaps above `refuse_gaps_pct` (95 %);
2. the grade follows the predicted heading error (95 %, worst over the poses; heading_error.py):
   GOOD at most 0.5 deg, ACCEPTABLE at most 1.5 deg, POOR above, each with an exit value
   (hysteresis: a GOOD fit stays GOOD up to 0.6 deg, an ACCEPTABLE one up to 1.8 deg); the dip's
   deviation from the model (or its spread without a location) is graded beside it.
Coverage, variance, wobble, fit error and RMS residual are figures for the technician (their
`Gates` limits colour them in the studio); they no longer grade the fit: on the emulator a
45 s figure-eight with 27-39 % of MotionCal's regions empty calibrates to 0.03 uT.

Tuned on `simulate("figure-eight")` at 50 Hz, quantised to 0.1 uT, replayed through the live
calibrator every 0.25 s and compared with the board's true distortion
(tests/test_calibration_tuning.py; `--slow` for 20 seeds at 0.35 uT and 10 at 1 uT):
- partial arc: fits whose full-model predicted field error was at most 1 uT were within
  1.23 uT of the truth (field error over all directions), the ones above it up to 25 uT off;
  no fit of fewer than `min_samples[ELLIPSOID]` distinct samples is trusted (nothing bounds the
  soft iron a simpler model leaves);
- outcome: the worst ACCEPTED fit was 0.54 uT off (0.39 uT at 1 uT noise), the first
  acceptance came after 4.3-7.2 s of figure-eight (12.9-16.3 s at 1 uT), every run ended
  accepted, and the true heading error was within the predicted one in 95 % of the accepted
  refits (93 % at 1 uT);
- the dip limits are unchanged: measured dip on the figure-eight 73.6-74.4 deg against WMM
  74.4 deg; without a location the figure-eight's own accelerations give a spread of 2.5-3.9
  deg with a correct calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from compass_studio.calibration.expected import ExpectedField
from compass_studio.calibration.heading_error import HeadingPrediction
from compass_studio.calibration.model import (
    CoverageReport,
    FitModel,
    FitResult,
    FloatArray,
    QualityFigures,
    QualityReport,
    Reason,
    Verdict,
)
from compass_studio.calibration.sample_selector import SampleSet
from protocol import STANDARD_GRAVITY_MPS2


@dataclass(frozen=True)
class Limit:
    """A graded figure's limits: enter/exit for GOOD and for ACCEPTABLE (exit >= enter)."""

    good_enter: float
    good_exit: float
    acceptable_enter: float
    acceptable_exit: float


def grade(value: float | None, limit: Limit) -> str:
    """A figure shown against its limit (no hysteresis: a figure, not a verdict): good,
    acceptable, poor, or "" when there is no figure."""
    if value is None or not math.isfinite(value):
        return ""
    if value <= limit.good_enter:
        return "good"
    return "acceptable" if value <= limit.acceptable_enter else "poor"


@dataclass(frozen=True)
class Gates:
    """Every threshold the verdict uses. Defaults: the tuned values (module docstring)."""

    min_samples: dict[FitModel, int] = field(
        default_factory=lambda: {
            FitModel.HARD_IRON: 12,
            FitModel.DIAGONAL: 40,
            FitModel.ELLIPSOID: 80,
        }
    )
    #: the verdict: predicted heading error (95 %, worst over the poses), deg
    heading_error_deg: Limit = Limit(0.5, 0.6, 1.5, 1.8)
    #: partial arc: the full model's predicted field error (95 %, worst direction) above this
    refuse_field_uncertainty_ut: float = 1.0
    #: a safety net only (the prediction judges the fit): nearly no direction covered
    refuse_gaps_pct: float = 95.0
    #: guidance only (the studio grades these figures beside the verdict; they do not gate it)
    gaps_pct: Limit = Limit(15.0, 20.0, 35.0, 40.0)
    variance_pct: Limit = Limit(2.5, 3.0, 4.5, 5.0)
    wobble_pct: Limit = Limit(5.0, 6.0, 12.0, 15.0)
    fit_error_pct: Limit = Limit(2.5, 3.0, 5.0, 6.0)
    rms_residual_ut: Limit = Limit(1.5, 2.0, 3.0, 3.5)
    dip_deviation_deg: Limit = Limit(3.0, 4.0, 6.0, 7.0)
    field_min_ut: float = 10.0
    field_max_ut: float = 90.0
    field_model_tolerance_pct: float = 30.0
    refuse_dip_deviation_deg: float = 15.0
    #: without a location: the dip's robust spread between poses (accelerometer motion included)
    dip_spread_deg: Limit = Limit(5.0, 6.0, 8.0, 10.0)
    refuse_dip_spread_deg: float = 20.0
    soft_iron_diagonal_min: float = 0.2
    soft_iron_diagonal_max: float = 5.0
    soft_iron_offdiagonal_max: float = 1.0
    refuse_saturated_fraction: float = 0.01
    #: accelerometer samples used for the dip: | |a| - g | below this (quasi-static)
    dip_accel_tolerance_mps2: float = 1.5


DEFAULT_GATES = Gates()


@dataclass(frozen=True)
class Prediction:
    """What the engine predicted for one fit: its heading figures, the full model's field error
    (the partial-arc check) and the inclination both assumed."""

    heading: HeadingPrediction
    full_model_field_error_ut: float
    inclination_deg: float


_COVERAGE_HINT = "rotate the unit slowly through every orientation (a figure-eight in the air)"
_STEADY_HINT = (
    "turn the unit slowly, away from steel, magnets and running electronics, and start again"
)


def dip_figures(
    fit: FitResult | None, samples: SampleSet, gates: Gates = DEFAULT_GATES
) -> tuple[float | None, float | None]:
    """Median dip angle (deg, positive: field below the horizontal) and its robust spread."""
    if fit is None or len(samples) == 0:
        return None, None
    accel = samples.accel_mps2
    ok = np.all(np.isfinite(accel), axis=1)
    if not ok.any():
        return None, None
    a = accel[ok]
    a_norm = np.linalg.norm(a, axis=1)
    still = np.abs(a_norm - STANDARD_GRAVITY_MPS2) < gates.dip_accel_tolerance_mps2
    if int(still.sum()) < 5:
        return None, None
    bc = fit.apply(samples.mag_ut[ok][still])
    down = -a[still] / a_norm[still][:, None]
    s = np.sum(bc * down, axis=1) / np.linalg.norm(bc, axis=1)
    dip = np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))
    median = _median(dip)
    spread = 1.4826 * _median(np.abs(dip - median))
    return median, spread


def _median(values: FloatArray) -> float:
    """The median of finite values: np.median's result without its first-call import of
    numpy.ma (18-40 ms of every short CLI run)."""
    ordered = np.sort(values)
    n = len(ordered)
    return float(ordered[n // 2]) if n % 2 else float(0.5 * (ordered[n // 2 - 1] + ordered[n // 2]))


def figures_for(
    fit: FitResult | None,
    coverage: CoverageReport | None,
    samples: SampleSet,
    expected: ExpectedField | None,
    gates: Gates = DEFAULT_GATES,
    *,
    prediction: Prediction | None = None,
    samples_fitted: int | None = None,
) -> QualityFigures:
    """Collect every figure the gates look at."""
    dip, dip_std = dip_figures(fit, samples, gates)
    pred = prediction.heading if prediction is not None else None
    field_ut = fit.field_ut if fit else math.nan
    exp_ut = expected.intensity_ut if expected else None
    deviation = 100.0 * (field_ut - exp_ut) / exp_ut if (fit is not None and exp_ut) else None
    w = fit.soft_iron_inverse_matrix if fit else np.eye(3)
    diag = np.diag(w)
    off = np.abs(w[np.triu_indices(3, 1)])
    return QualityFigures(
        sample_count=len(samples),
        gaps_pct=coverage.gaps_pct if coverage else 100.0,
        variance_pct=coverage.variance_pct if coverage else math.nan,
        wobble_pct=coverage.wobble_pct if coverage else math.nan,
        fit_error_pct=fit.fit_error_pct if fit else math.nan,
        rms_residual_ut=fit.rms_residual_ut if fit else math.nan,
        field_ut=field_ut,
        expected_field_ut=exp_ut,
        field_deviation_pct=deviation,
        dip_deg=dip,
        expected_inclination_deg=expected.inclination_deg if expected else None,
        dip_std_deg=dip_std,
        soft_iron_diagonal_min=float(diag.min()),
        soft_iron_diagonal_max=float(diag.max()),
        soft_iron_offdiagonal_max=float(off.max()),
        saturated_fraction=samples.saturated_fraction,
        saturated_axes=samples.saturated_axes,
        predicted_heading_error_deg=pred.worst_deg if pred else None,
        predicted_heading_rms_deg=pred.rms_deg if pred else None,
        predicted_field_error_ut=prediction.full_model_field_error_ut if prediction else None,
        prediction_inclination_deg=prediction.inclination_deg if prediction else None,
        samples_fitted=samples_fitted if samples_fitted is not None else len(samples),
    )


def refusals(
    figures: QualityFigures,
    coverage: CoverageReport | None,
    gates: Gates = DEFAULT_GATES,
    model: FitModel = FitModel.HARD_IRON,
) -> list[Reason]:
    """Reasons that refuse a fit outright, each with a hint."""
    out: list[Reason] = []
    f = figures
    if f.saturated_fraction > gates.refuse_saturated_fraction and f.saturated_axes:
        axes = ", ".join(f.saturated_axes)
        out.append(
            Reason(
                "saturation",
                f"axis {axes} saturated in {100 * f.saturated_fraction:.1f} % of the samples",
                "move away from the battery charger, magnets or steel; if it persists the "
                "board's own field is too strong for the sensor range",
                refuses=True,
            )
        )
    need = gates.min_samples[model]
    if f.sample_count < need:
        out.append(
            Reason(
                "too_few_samples",
                f"{f.sample_count} distinct sample{'' if f.sample_count == 1 else 's'}, "
                f"{need} needed",
                coverage.hint if coverage and coverage.hint else _COVERAGE_HINT,
                refuses=True,
            )
        )
    if f.gaps_pct > gates.refuse_gaps_pct:
        out.append(
            Reason(
                "coverage",
                f"coverage too small: gaps {f.gaps_pct:.0f} % "
                f"(at most {gates.refuse_gaps_pct:.0f} %)",
                coverage.hint if coverage and coverage.hint else _COVERAGE_HINT,
                refuses=True,
            )
        )
    if (
        f.predicted_field_error_ut is not None
        and not f.predicted_field_error_ut <= gates.refuse_field_uncertainty_ut
    ):
        shown = (
            "cannot be bounded"
            if not math.isfinite(f.predicted_field_error_ut)
            else f"could be {f.predicted_field_error_ut:.1f} uT off"
        )
        out.append(
            Reason(
                "partial_arc",
                f"the samples do not pin the full model down yet: the field {shown} "
                f"(at most {gates.refuse_field_uncertainty_ut:g} uT at 95 %)",
                coverage.hint if coverage and coverage.hint else _COVERAGE_HINT,
                refuses=True,
            )
        )
    if math.isfinite(f.field_ut) and not gates.field_min_ut <= f.field_ut <= gates.field_max_ut:
        hint = (
            "a magnet or steel nearby: move away from it and start again"
            if f.field_ut > gates.field_max_ut
            else "the field is implausibly weak: check the sensor and rotate through more ways"
        )
        out.append(
            Reason(
                "field_range",
                f"field {f.field_ut:.0f} uT is outside {gates.field_min_ut:.0f}-"
                f"{gates.field_max_ut:.0f} uT",
                hint,
                refuses=True,
            )
        )
    elif (
        f.field_deviation_pct is not None
        and abs(f.field_deviation_pct) > gates.field_model_tolerance_pct
    ):
        out.append(
            Reason(
                "field_vs_model",
                f"field {f.field_ut:.1f} uT is {f.field_deviation_pct:+.0f} % from the "
                f"World Magnetic Model's {f.expected_field_ut:.1f} uT here",
                "steel or a magnet nearby, or the wrong location is set: move to open space",
                refuses=True,
            )
        )
    if (
        f.soft_iron_diagonal_min < gates.soft_iron_diagonal_min
        or f.soft_iron_diagonal_max > gates.soft_iron_diagonal_max
        or f.soft_iron_offdiagonal_max >= gates.soft_iron_offdiagonal_max
    ):
        out.append(
            Reason(
                "soft_iron",
                f"soft-iron matrix implausible (diagonal {f.soft_iron_diagonal_min:.2f}-"
                f"{f.soft_iron_diagonal_max:.2f}, off-diagonal up to "
                f"{f.soft_iron_offdiagonal_max:.2f})",
                _COVERAGE_HINT,
                refuses=True,
            )
        )
    if f.dip_deg is not None and f.expected_inclination_deg is not None:
        if abs(f.dip_deg - f.expected_inclination_deg) > gates.refuse_dip_deviation_deg:
            out.append(
                Reason(
                    "dip",
                    f"dip angle {f.dip_deg:.0f} deg, the World Magnetic Model says "
                    f"{f.expected_inclination_deg:.0f} deg here",
                    "local field distorted (steel, magnets) or the location is wrong: move to "
                    "open space",
                    refuses=True,
                )
            )
    elif f.dip_std_deg is not None and f.dip_std_deg > gates.refuse_dip_spread_deg:
        out.append(
            Reason(
                "dip",
                f"dip angle varies by {f.dip_std_deg:.0f} deg between orientations",
                "local field distorted (steel, magnets nearby): move to open space",
                refuses=True,
            )
        )
    return out


def _dip_row(f: QualityFigures, gates: Gates) -> tuple[str, float, Limit, str, str, str] | None:
    """With a location: |dip - inclination|; without: the dip's spread between poses."""
    if f.dip_deg is None:
        return None
    if f.expected_inclination_deg is not None:
        dev = abs(f.dip_deg - f.expected_inclination_deg)
        return ("dip", dev, gates.dip_deviation_deg, "dip deviation", " deg", _STEADY_HINT)
    if f.dip_std_deg is None:
        return None
    return ("dip", f.dip_std_deg, gates.dip_spread_deg, "dip spread", " deg", _STEADY_HINT)


def graded(
    figures: QualityFigures,
    coverage: CoverageReport | None,
    previous: Verdict | None,
    gates: Gates = DEFAULT_GATES,
) -> tuple[Verdict, list[Reason]]:
    """GOOD / ACCEPTABLE / POOR from the predicted heading error (and the dip), with hysteresis
    on `previous`."""
    rows: list[tuple[str, float, Limit, str, str, str]] = [
        (
            "heading_error",
            _finite_or_inf(figures.predicted_heading_error_deg),
            gates.heading_error_deg,
            "predicted heading error",
            " deg",
            _heading_hint(figures, coverage, gates),
        )
    ]
    dip_row = _dip_row(figures, gates)
    if dip_row is not None:
        rows.append(dip_row)
    values = [r[1] for r in rows]

    def within(attr: str) -> bool:
        return all(v <= getattr(r[2], attr) for v, r in zip(values, rows, strict=True))

    if within("good_enter") or (previous is Verdict.GOOD and within("good_exit")):
        return Verdict.GOOD, []
    holding = previous in (Verdict.GOOD, Verdict.ACCEPTABLE)
    if within("acceptable_enter") or (holding and within("acceptable_exit")):
        verdict = Verdict.ACCEPTABLE
        limit_attr = "good_exit" if previous is Verdict.GOOD else "good_enter"
    else:
        verdict = Verdict.POOR
        limit_attr = "acceptable_exit" if holding else "acceptable_enter"
    reasons = []
    for v, (code, _, limit, label, unit, hint) in zip(values, rows, strict=True):
        bound = getattr(limit, limit_attr)
        if v > bound:
            shown = "not predictable" if math.isinf(v) else f"{v:.2f}{unit}"
            reasons.append(Reason(code, f"{label} {shown} (limit {bound:g}{unit})", hint))
    return verdict, reasons


def _finite_or_inf(value: float | None) -> float:
    return value if value is not None and math.isfinite(value) else math.inf


def _heading_hint(figures: QualityFigures, coverage: CoverageReport | None, gates: Gates) -> str:
    """What lowers the predicted error: a steadier field, the missing orientations, or time."""
    if math.isfinite(figures.rms_residual_ut) and (
        figures.rms_residual_ut > gates.rms_residual_ut.good_enter
    ):
        return _STEADY_HINT
    if coverage is not None and coverage.hint:
        return coverage.hint
    return "keep rotating the unit slowly through every orientation: more samples, less error"


def assess(
    fit: FitResult | None,
    coverage: CoverageReport | None,
    samples: SampleSet,
    *,
    expected: ExpectedField | None = None,
    previous: Verdict | None = None,
    gates: Gates = DEFAULT_GATES,
    extra_reasons: tuple[Reason, ...] = (),
    prediction: Prediction | None = None,
    samples_fitted: int | None = None,
) -> QualityReport:
    """The verdict on `fit` (None: the fit failed, see `extra_reasons`)."""
    figures = figures_for(
        fit,
        coverage,
        samples,
        expected,
        gates,
        prediction=prediction,
        samples_fitted=samples_fitted,
    )
    model = fit.model if fit else FitModel.HARD_IRON
    hard = list(extra_reasons) + refusals(figures, coverage, gates, model)
    if fit is None or any(r.refuses for r in hard):
        if fit is None and not any(r.refuses for r in hard):
            hard.append(Reason("fit_failed", "no fit", _COVERAGE_HINT, refuses=True))
        return QualityReport(Verdict.REFUSED, fit, coverage, figures, tuple(hard))
    verdict, soft = graded(figures, coverage, previous, gates)
    return QualityReport(verdict, fit, coverage, figures, tuple(hard + soft))
