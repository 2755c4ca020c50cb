"""Calibration maths: fits (all samples, through an accumulated scatter matrix), the predicted
heading error that drives the verdict, sample selection, coverage, quality gates, interference
inspection, the site's expected field and the live calibrator. No I/O, no Qt: files and records
live in `compass_studio.files`, the write-back in `compass_studio.device`.

Model: ``Bc = W^-1 (Br - V)`` (raw field Br, hard iron V in uT, soft-iron inverse W^-1
symmetric with unit determinant), ``|Bc| = B`` carried separately.
"""

from typing import TYPE_CHECKING, Any

from compass_studio.calibration.coverage import REGION_CENTRES, REGION_COUNT, coverage, turn_hint
from compass_studio.calibration.engine import calibrate
from compass_studio.calibration.expected import ExpectedField, expected_field
from compass_studio.calibration.fits import (
    FitError,
    fit,
    fit_diagonal,
    fit_ellipsoid,
    fit_hard_iron,
)
from compass_studio.calibration.heading_error import HeadingPrediction, true_heading_error_deg
from compass_studio.calibration.live import LiveCalibrator, LiveSnapshot
from compass_studio.calibration.model import (
    CoverageReport,
    FitModel,
    FitResult,
    FitUncertainty,
    QualityFigures,
    QualityReport,
    Reason,
    Verdict,
)
from compass_studio.calibration.quality import DEFAULT_GATES, Gates, Limit, assess, grade
from compass_studio.calibration.sample_selector import SampleSelector, SampleSet
from compass_studio.calibration.scatter import (
    Scatter,
    ScatterAccumulator,
    fit_scatter,
    scatter_of,
)

if TYPE_CHECKING:
    from compass_studio.calibration.interference import (
        InterferenceMonitor,
        InterferenceReport,
        Segment,
        inspect_interference,
    )

#: imported on first use: scipy (interference) costs seconds, and a calibration of a recording
#: needs none of it
_LAZY = {
    "InterferenceMonitor": "interference",
    "InterferenceReport": "interference",
    "Segment": "interference",
    "inspect_interference": "interference",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


__all__ = [
    "DEFAULT_GATES",
    "REGION_CENTRES",
    "REGION_COUNT",
    "CoverageReport",
    "ExpectedField",
    "FitError",
    "FitModel",
    "FitResult",
    "FitUncertainty",
    "Gates",
    "HeadingPrediction",
    "InterferenceMonitor",
    "InterferenceReport",
    "Limit",
    "LiveCalibrator",
    "LiveSnapshot",
    "QualityFigures",
    "QualityReport",
    "Reason",
    "SampleSelector",
    "SampleSet",
    "Scatter",
    "ScatterAccumulator",
    "Segment",
    "Verdict",
    "assess",
    "calibrate",
    "coverage",
    "expected_field",
    "fit",
    "fit_diagonal",
    "fit_ellipsoid",
    "fit_hard_iron",
    "fit_scatter",
    "grade",
    "inspect_interference",
    "scatter_of",
    "true_heading_error_deg",
    "turn_hint",
]
