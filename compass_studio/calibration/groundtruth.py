"""How far a calibration is from a known board distortion (QA against the emulator's truth).

Owns `CalibrationError` and `calibration_error()`. Takes the true ``V`` and ``W`` as arrays, so
the engine never imports the emulator. Pure, any thread.

Figures: hard-iron error |V_fit - V| (uT); soft-iron error, the largest absolute element
difference of W^-1 (both normalised to det 1; 0.003 = 0.3 % of the unit diagonal); and the
field error, the largest vector error of the corrected field over every direction of a field of
the true strength, ``max |W_fit^-1 (W b + V - V_fit) - det(W)^(1/3) b|`` (uT), which is what a
heading computed from the calibration suffers. With the site's inclination, also the true
heading error (`heading_error.true_heading_error_deg`: the worst over 36 headings x roll and
pitch in {-40, 0, 40} deg, noise-free, tilt exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.coverage import fibonacci_sphere
from compass_studio.calibration.heading_error import true_heading_error_deg
from compass_studio.calibration.interference import CalibrationLike

_DIRECTIONS = fibonacci_sphere(2000)


@dataclass(frozen=True)
class CalibrationError:
    hard_iron_ut: float
    soft_iron_max_abs: float
    field_error_ut: float
    heading_error_deg: float = math.nan

    @property
    def soft_iron_pct(self) -> float:
        return 100.0 * self.soft_iron_max_abs


def calibration_error(
    calibration: CalibrationLike,
    *,
    hard_iron_ut: npt.ArrayLike,
    soft_iron: npt.ArrayLike,
    field_ut: float,
    inclination_deg: float | None = None,
) -> CalibrationError:
    """Compare a calibration with the true ``Br = W Bc + V`` at field strength `field_ut`
    (and, given `inclination_deg`, the heading error it leaves)."""
    v_true = np.asarray(hard_iron_ut, dtype=np.float64).reshape(3)
    w_true = np.asarray(soft_iron, dtype=np.float64).reshape(3, 3)
    scale = float(np.cbrt(np.linalg.det(w_true)))
    w_inv_true = np.linalg.inv(w_true) * scale
    v_fit = np.asarray(calibration.offset_ut, dtype=np.float64).reshape(3)
    w_inv_fit = np.asarray(calibration.soft_iron_inverse, dtype=np.float64).reshape(3, 3)
    b = _DIRECTIONS * field_ut
    raw = b @ w_true.T + v_true
    corrected = (raw - v_fit) @ w_inv_fit.T
    field_error = float(np.max(np.linalg.norm(corrected - scale * b, axis=1)))
    heading = (
        math.nan
        if inclination_deg is None
        else true_heading_error_deg(
            v_fit,
            w_inv_fit,
            hard_iron_ut=v_true,
            soft_iron=w_true,
            field_ut=field_ut,
            inclination_deg=inclination_deg,
        )
    )
    return CalibrationError(
        hard_iron_ut=float(np.linalg.norm(v_fit - v_true)),
        soft_iron_max_abs=float(np.max(np.abs(w_inv_fit - w_inv_true))),
        field_error_ut=field_error,
        heading_error_deg=heading,
    )
