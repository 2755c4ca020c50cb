"""What a QA report says, as plain frozen values: the unit, the site and the model's field,
the calibration with every figure against its gate, the heading check, the interference
history and a note. Built by the CLI's jobs or the studio; read by `pdf.py` and `table.py`.
Pure, any thread.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.quality import DEFAULT_GATES, Gates, grade
from compass_studio.files.calfile import CalibrationFile

if TYPE_CHECKING:  # the type only: the inspection module imports scipy
    from compass_studio.calibration.interference_history import HistorySegment

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "CalibrationSection",
    "FigureRow",
    "InterferenceSection",
    "QaReport",
    "SiteSection",
    "UnitIdentity",
    "calibration_rows",
]


@dataclass(frozen=True)
class UnitIdentity:
    name: str | None = None
    serial: int | None = None
    firmware: str | None = None
    address: str | None = None

    @property
    def serial_text(self) -> str:
        return "-" if self.serial is None else f"0x{self.serial:08X}"


@dataclass(frozen=True)
class SiteSection:
    """The site (None: not known) and the World Magnetic Model's field there on `date`."""

    location: tuple[float, float] | None
    date: dt.date
    field_ut: float | None = None
    inclination_deg: float | None = None
    declination_deg: float | None = None
    model_name: str | None = None

    @classmethod
    def at(cls, location: tuple[float, float] | None, date: dt.date) -> SiteSection:
        """The model's field at `location` on `date` (nothing without a location)."""
        from compass_studio.calibration.expected import expected_field
        from compass_studio.calibration.wmm import decimal_year

        if location is None:
            return cls(None, date)
        f = expected_field(location[0], location[1], 0.1, decimal_year(date))
        return cls(
            location, date, f.intensity_ut, f.inclination_deg, f.declination_deg, f.model_name
        )


@dataclass(frozen=True, eq=False)
class CalibrationSection:
    """A calibration (its file form: model, coefficients, figures and verdict), the raw samples
    behind it for the ellipsoid plots (M x 3 uT; None: not at hand), and the write-back."""

    calibration: CalibrationFile
    raw_ut: FloatArray | None = None
    source: str = ""
    written: bool | None = None  # None: not asked
    write_steps: tuple[tuple[str, bool, str], ...] = ()

    @property
    def verdict(self) -> str:
        v = self.calibration.quality.get("verdict")
        return v if isinstance(v, str) else "unknown"

    @property
    def reasons(self) -> list[str]:
        text = self.calibration.quality.get("reasons")
        return [r.strip() for r in text.split(";") if r.strip()] if isinstance(text, str) else []

    def calibrated_ut(self) -> FloatArray | None:
        """The raw samples corrected with the calibration: Bc = W^-1 (Br - V)."""
        if self.raw_ut is None:
            return None
        cal = self.calibration
        w = np.asarray(cal.soft_iron_inverse, dtype=np.float64)
        return np.asarray((self.raw_ut - np.asarray(cal.offset_ut)) @ w.T, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class InterferenceSection:
    """A session's interference history and the traces behind it."""

    source: str
    calibration: str
    segments: tuple[HistorySegment, ...]
    flagged_pct: float
    duration_s: float
    field_ut_median: float | None
    dip_deg_median: float | None
    baseline_field_ut: float
    baseline_dip_deg: float | None
    field_tolerance_ut: float
    dip_tolerance_deg: float
    t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    field_ut: FloatArray = field(default_factory=lambda: np.zeros(0))
    dip_deg: FloatArray = field(default_factory=lambda: np.zeros(0))

    @property
    def verdict(self) -> str:
        return "flagged" if self.segments else "clean"


@dataclass(frozen=True)
class QaReport:
    unit: UnitIdentity
    site: SiteSection
    created: dt.datetime = field(default_factory=lambda: dt.datetime.now(dt.UTC))
    operator: str | None = None
    station: str | None = None
    calibration: CalibrationSection | None = None
    interference: InterferenceSection | None = None
    note: str = ""


@dataclass(frozen=True)
class FigureRow:
    """One figure against its gate: name, value, unit, gate in words, grade (good,
    acceptable, poor, refused, or "" when not graded)."""

    name: str
    value: float | None
    unit: str
    gate: str
    grade: str


def _q(cal: CalibrationFile, key: str) -> float | None:
    v = cal.quality.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def calibration_rows(cal: CalibrationFile, gates: Gates = DEFAULT_GATES) -> list[FigureRow]:
    """Every figure of a calibration against its gate (quality.py's), verdict's figure first."""
    rows = [
        FigureRow(
            "predicted heading error (95 %, worst pose)",
            _q(cal, "predicted_heading_error_deg"),
            "deg",
            f"good <= {gates.heading_error_deg.good_enter:g}, "
            f"acceptable <= {gates.heading_error_deg.acceptable_enter:g}",
            grade(_q(cal, "predicted_heading_error_deg"), gates.heading_error_deg),
        ),
        FigureRow(
            "predicted heading error (95 %, RMS)",
            _q(cal, "predicted_heading_rms_deg"),
            "deg",
            "(shown)",
            "",
        ),
    ]
    samples = _q(cal, "sample_count")
    need = gates.min_samples[cal.model]
    rows.append(
        FigureRow(
            "samples kept",
            samples,
            "",
            f">= {need} for model {int(cal.model)}",
            "" if samples is None else ("good" if samples >= need else "refused"),
        )
    )
    for name, key, limit, unit in (
        ("coverage gaps", "gaps_pct", gates.gaps_pct, "%"),
        ("variance of |B|", "variance_pct", gates.variance_pct, "%"),
        ("wobble", "wobble_pct", gates.wobble_pct, "%"),
        ("fit error", "fit_error_pct", gates.fit_error_pct, "%"),
        ("RMS residual", "rms_residual_ut", gates.rms_residual_ut, "uT"),
    ):
        value = _q(cal, key)
        gate = f"good <= {limit.good_enter:g}, acceptable <= {limit.acceptable_enter:g}"
        rows.append(FigureRow(name, value, unit, gate, grade(value, limit)))
    field_ut = cal.field_ut
    expected = _q(cal, "expected_field_ut")
    field_ok = gates.field_min_ut <= field_ut <= gates.field_max_ut
    gate = f"{gates.field_min_ut:g}-{gates.field_max_ut:g} uT"
    if expected is not None:
        gate += f", within {gates.field_model_tolerance_pct:g} % of the model's {expected:.1f}"
        field_ok = field_ok and abs(field_ut - expected) <= (
            gates.field_model_tolerance_pct / 100.0 * expected
        )
    rows.append(FigureRow("field |B|", field_ut, "uT", gate, "good" if field_ok else "refused"))
    dip, inclination = _q(cal, "dip_deg"), _q(cal, "expected_inclination_deg")
    if inclination is not None:
        rows.append(
            FigureRow(
                "dip angle",
                dip,
                "deg",
                f"within {gates.dip_deviation_deg.good_enter:g} of the model's "
                f"{inclination:.1f} (refused beyond {gates.refuse_dip_deviation_deg:g})",
                grade(None if dip is None else abs(dip - inclination), gates.dip_deviation_deg),
            )
        )
    else:
        rows.append(
            FigureRow(
                "dip spread between poses",
                _q(cal, "dip_std_deg"),
                "deg",
                f"good <= {gates.dip_spread_deg.good_enter:g}, acceptable <= "
                f"{gates.dip_spread_deg.acceptable_enter:g}",
                grade(_q(cal, "dip_std_deg"), gates.dip_spread_deg),
            )
        )
    saturated = _q(cal, "saturated_fraction")
    rows.append(
        FigureRow(
            "saturated samples",
            None if saturated is None else 100.0 * saturated,
            "%",
            f"<= {100 * gates.refuse_saturated_fraction:g}",
            ""
            if saturated is None
            else ("good" if saturated <= gates.refuse_saturated_fraction else "refused"),
        )
    )
    return rows
