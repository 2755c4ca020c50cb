"""One calibration attempt: fit every sample, predict the heading error, judge by it.

Owns `calibrate()`, the pipeline the live calibrator and the CLI share. Pure (any thread).

1. Enough distinct kept samples for even the 4-parameter fit? Otherwise refused ("too few
   samples"). The kept samples (`SampleSet`) are for coverage, the dip and the views; the fits
   use every sample behind the `Scatter` (all that were fed; from the kept ones if none given).
2. Each model (10, 7, 4 parameters) is solved from the scatter matrix with its covariance
   (`scatter.fit_scatter`), and its heading error predicted (`heading_error.predict`) at the
   site's inclination (else the measured dip). A simpler model is predicted against the richest
   fit as its reference, so the soft iron it leaves uncorrected counts; it is not even evaluated
   when that bias alone exceeds the richest fit's prediction.
3. The model with the lowest predicted error wins (the richest on a tie), and the verdict
   follows its prediction (`quality.graded`). Refused whatever the prediction says when the fit
   is unsafe: the richest fit's predicted field error above `Gates.refuse_field_uncertainty_ut`
   (a partial arc: the data do not pin the full model down, so neither its soft iron nor a
   simpler model's bias is known), saturation, field or dip far from the model, soft iron out of
   range. Coverage gives the hints (which way to turn) and is a last safety net only.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from compass_studio.calibration.coverage import coverage
from compass_studio.calibration.expected import ExpectedField
from compass_studio.calibration.fits import FitError
from compass_studio.calibration.heading_error import (
    HeadingPrediction,
    device_fields,
    heading_errors_deg,
    predict,
)
from compass_studio.calibration.model import FitModel, FitResult, QualityReport, Reason, Verdict
from compass_studio.calibration.quality import DEFAULT_GATES, Gates, Prediction, assess, dip_figures
from compass_studio.calibration.sample_selector import SampleSet
from compass_studio.calibration.scatter import Scatter, fit_scatter, scatter_of

_log = logging.getLogger(__name__)

_MODELS_RICHEST_FIRST = (FitModel.ELLIPSOID, FitModel.DIAGONAL, FitModel.HARD_IRON)
#: inclination assumed when neither a site nor the accelerometer gives one (mid latitudes)
FALLBACK_INCLINATION_DEG = 65.0


def calibrate(
    samples: SampleSet,
    *,
    scatter: Scatter | None = None,
    expected: ExpectedField | None = None,
    previous: Verdict | None = None,
    gates: Gates = DEFAULT_GATES,
    models: tuple[FitModel, ...] = _MODELS_RICHEST_FIRST,
) -> QualityReport:
    """Fit and judge; never raises for bad data (the report says what is wrong)."""
    scat = scatter if scatter is not None else scatter_of(samples.mag_ut)

    def judge(
        result: FitResult | None,
        reasons: tuple[Reason, ...] = (),
        prediction: Prediction | None = None,
    ) -> QualityReport:
        inc = prediction.inclination_deg if prediction else None
        cov = coverage(result.calibrated_ut, inclination_deg=inc) if result else None
        return assess(
            result,
            cov,
            samples,
            expected=expected,
            previous=previous,
            gates=gates,
            extra_reasons=reasons,
            prediction=prediction,
            samples_fitted=scat.count,
        )

    if len(samples) < gates.min_samples[FitModel.HARD_IRON]:
        return judge(None)
    fits: list[FitResult] = []
    failure: FitError | None = None
    for model in sorted(models, key=int, reverse=True):
        if len(samples) < gates.min_samples[model]:
            continue
        try:
            fits.append(fit_scatter(scat, model, samples.mag_ut))
        except FitError as exc:
            _log.debug("%d-parameter fit failed: %s", int(model), exc)
            failure = failure or exc
    if not fits:
        return judge(None, (_fit_failed(failure or FitError("no model could be solved")),))
    richest = fits[0]
    inclination = _inclination(richest, samples, expected, gates)
    rich_pred = predict(richest, inclination)
    # without the full model nothing bounds the distortion a simpler one leaves: not safe yet
    full_model_error_ut = (
        rich_pred.field_error_ut if richest.model is max(models, key=int) else math.inf
    )
    candidates: list[tuple[FitResult, HeadingPrediction]] = [(richest, rich_pred)]
    for lower in fits[1:]:
        if _bias_deg(lower, richest, inclination) >= rich_pred.worst_deg:
            continue  # its uncorrected distortion alone is worse than the richer fit
        candidates.append((lower, predict(lower, inclination, reference=richest)))
    # lowest predicted error first; the sort is stable, so the richer model wins a tie
    candidates.sort(key=lambda c: c[1].worst_deg)
    first: QualityReport | None = None
    for result, heading in candidates:
        report = judge(result, prediction=Prediction(heading, full_model_error_ut, inclination))
        if report.verdict is not Verdict.REFUSED:
            return report
        first = first or report
    assert first is not None
    return first


def _inclination(
    fit: FitResult, samples: SampleSet, expected: ExpectedField | None, gates: Gates
) -> float:
    """The site's inclination, else the dip the fit measures, else a mid-latitude value."""
    if expected is not None and expected.inclination_deg is not None:
        return float(expected.inclination_deg)
    dip, _ = dip_figures(fit, samples, gates)
    return float(dip) if dip is not None and math.isfinite(dip) else FALLBACK_INCLINATION_DEG


def _bias_deg(lower: FitResult, reference: FitResult, inclination_deg: float) -> float:
    """The largest heading error of `lower` over the poses if `reference` were the truth."""
    w_ref = np.linalg.inv(reference.soft_iron_inverse_matrix)
    raw = device_fields(reference.field_ut, inclination_deg) @ w_ref.T + reference.offset
    return float(np.max(np.abs(heading_errors_deg(lower.apply(raw)))))


def _fit_failed(exc: FitError) -> Reason:
    return Reason(
        "fit_failed",
        f"fit failed: {exc}",
        "rotate the unit slowly through every orientation (a figure-eight in the air)",
        refuses=True,
    )
