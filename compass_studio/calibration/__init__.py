"""Calibration engine: fits (all samples, through an accumulated scatter matrix), the predicted
heading error that drives the verdict, sample selection, coverage, quality gates, interference
inspection, JSON calibration files, records (SQLite/PostgreSQL), write-back over bleak, and the
live calibrator. No Qt anywhere: the GUI and the CLI both use it.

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
from compass_studio.calibration.quality import DEFAULT_GATES, Gates, Limit, assess
from compass_studio.calibration.sample_selector import SampleSelector, SampleSet
from compass_studio.calibration.scatter import (
    Scatter,
    ScatterAccumulator,
    fit_scatter,
    scatter_of,
)

if TYPE_CHECKING:
    from compass_studio.calibration.calfile import CalFileError, CalibrationFile
    from compass_studio.calibration.interference import (
        InterferenceMonitor,
        InterferenceReport,
        Segment,
        inspect_interference,
    )
    from compass_studio.calibration.records import (
        CalibrationRecord,
        RecordStore,
        record_from_report,
    )
    from compass_studio.calibration.writeback import (
        StepResult,
        WriteBackReport,
        discard_calibration,
        write_calibration,
    )

#: imported on first use: scipy (interference), SQLAlchemy (records) and the BLE write-back
#: cost seconds, and a calibration of a recording needs none of the first
_LAZY = {
    "CalFileError": "calfile",
    "CalibrationFile": "calfile",
    "InterferenceMonitor": "interference",
    "InterferenceReport": "interference",
    "Segment": "interference",
    "inspect_interference": "interference",
    "CalibrationRecord": "records",
    "RecordStore": "records",
    "record_from_report": "records",
    "StepResult": "writeback",
    "WriteBackReport": "writeback",
    "discard_calibration": "writeback",
    "write_calibration": "writeback",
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
    "CalFileError",
    "CalibrationFile",
    "CalibrationRecord",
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
    "RecordStore",
    "SampleSelector",
    "SampleSet",
    "Scatter",
    "ScatterAccumulator",
    "Segment",
    "StepResult",
    "Verdict",
    "WriteBackReport",
    "assess",
    "calibrate",
    "coverage",
    "discard_calibration",
    "expected_field",
    "fit",
    "fit_diagonal",
    "fit_ellipsoid",
    "fit_hard_iron",
    "fit_scatter",
    "inspect_interference",
    "record_from_report",
    "scatter_of",
    "true_heading_error_deg",
    "turn_hint",
    "write_calibration",
]
