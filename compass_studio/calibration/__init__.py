"""Calibration engine (issue 5): fits, sample selection, coverage, quality gates and verdict,
interference inspection, JSON calibration files, records (SQLite/PostgreSQL), write-back over
bleak, and the live calibrator. No Qt anywhere: the GUI and the CLI both use it.

Model: ``Bc = W^-1 (Br - V)`` (raw field Br, hard iron V in uT, soft-iron inverse W^-1
symmetric with unit determinant), ``|Bc| = B`` carried separately.
"""

from compass_studio.calibration.calfile import CalFileError, CalibrationFile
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
from compass_studio.calibration.interference import (
    InterferenceMonitor,
    InterferenceReport,
    Segment,
    inspect_interference,
)
from compass_studio.calibration.live import LiveCalibrator, LiveSnapshot
from compass_studio.calibration.model import (
    CoverageReport,
    FitModel,
    FitResult,
    QualityFigures,
    QualityReport,
    Reason,
    Verdict,
)
from compass_studio.calibration.quality import DEFAULT_GATES, Gates, Limit, assess
from compass_studio.calibration.records import CalibrationRecord, RecordStore, record_from_report
from compass_studio.calibration.sample_selector import SampleSelector, SampleSet
from compass_studio.calibration.writeback import (
    StepResult,
    WriteBackReport,
    discard_calibration,
    write_calibration,
)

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
    "Gates",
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
    "inspect_interference",
    "record_from_report",
    "turn_hint",
    "write_calibration",
]
