"""The guided six-position procedure's live state: which face to put down next, how long the
unit has been still on the face it lies on, which faces are done, and every raw sample since
the procedure started (for the final fit).

Owns `ImuProcedure` (fed raw rows, pure numpy, Qt-free) and `ProcedureView` (what the panel
shows, a frozen value). Runs on the GUI thread, called from `StudioController.pump()` every
feed period (0.1 s), never per sample or per frame: one `feed()` looks at the newest
`HOLD_WINDOW_S` of samples only, so it costs the same at 10 or 200 Hz.

Stillness and the face down are judged by `calibration.inertial`'s own rules
(`window_is_still`, `face_of`), the ones `find_holds` applies to the whole recording when the
calibration is computed; a face counts as done after `HOLD_NEEDED_S` still on it (above
`find_holds`'s one-second minimum, so the final fit finds the hold, and six of them give the
gyroscope more than the 5 s still its good verdict asks for).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.inertial import (
    FACES,
    HOLD_ACCEL_STD_MPS2,
    HOLD_GYRO_RADPS,
    HOLD_WINDOW_S,
    face_of,
    window_is_still,
)

__all__ = ["FACE_ORDER", "HOLD_NEEDED_S", "MAX_PROCEDURE_S", "ImuProcedure", "ProcedureView"]

FloatArray = npt.NDArray[np.float64]

#: still seconds on one face before it counts as done
HOLD_NEEDED_S = 3.0
#: the order the panel asks for the faces (the emulator's six-face scenario's order)
FACE_ORDER = ("+Z", "-Z", "+X", "-X", "+Y", "-Y")
#: the procedure keeps at most this much stream time (s); later samples are not kept
MAX_PROCEDURE_S = 600.0
#: the largest angle (deg) between the measured gravity and the face's axis for a hold to count
#: on that face (a unit held half-way between two faces helps neither)
FACE_TOLERANCE_DEG = 20.0

assert set(FACE_ORDER) == set(FACES)


@dataclass(frozen=True)
class ProcedureView:
    """What the panel shows (a snapshot after the latest feed)."""

    started: bool
    samples: int
    duration_s: float
    done: tuple[str, ...]  # faces held long enough, in the order they were done
    next_face: str | None  # the face to put down next (None: all done)
    current_face: str | None  # the face the unit lies on now (None: on no face / no data)
    still: bool
    hold_s: float  # still on `current_face` this long
    hold_needed_s: float
    motion: str  # why the unit is not still ("" when still)
    gyro_measured: bool
    full: bool  # MAX_PROCEDURE_S reached: no more samples kept

    @property
    def complete(self) -> bool:
        return len(self.done) == len(FACE_ORDER)


@dataclass
class _Rows:
    t_s: list[FloatArray] = field(default_factory=list)
    accel_mps2: list[FloatArray] = field(default_factory=list)
    gyro_radps: list[FloatArray] = field(default_factory=list)
    count: int = 0


class ImuProcedure:
    """See the module docstring. `start()` begins (and forgets what was fed before)."""

    def __init__(self, hold_needed_s: float = HOLD_NEEDED_S) -> None:
        self.hold_needed_s = hold_needed_s
        self.started = False
        self._forget()

    def _forget(self) -> None:
        self._rows = _Rows()
        self._recent_t = np.zeros(0)
        self._recent_a = np.zeros((0, 3))
        self._recent_g = np.zeros((0, 3))
        self._done: list[str] = []
        self._hold_face: str | None = None
        self._hold_start_s = math.nan
        self._hold_s = 0.0
        self._still = False
        self._motion = ""
        self._gyro_measured = False
        self._full = False

    def start(self) -> None:
        self._forget()
        self.started = True

    def stop(self) -> None:
        """Forget everything; nothing is fed until `start()`."""
        self._forget()
        self.started = False

    # ------------------------------------------------------------------ feeding

    def feed(
        self, t_s: npt.ArrayLike, accel_mps2: npt.ArrayLike, gyro_radps: npt.ArrayLike
    ) -> None:
        """New raw rows (stream time s, m/s^2, rad/s with NaN rows where not measured)."""
        if not self.started:
            return
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3)
        g = np.asarray(gyro_radps, dtype=np.float64).reshape(-1, 3)
        if t.size == 0:
            return
        self._keep(t, a, g)
        keep = self._recent_t >= t[-1] - 2 * HOLD_WINDOW_S  # enough for one window
        self._recent_t = np.concatenate([self._recent_t[keep], t])
        self._recent_a = np.concatenate([self._recent_a[keep], a])
        self._recent_g = np.concatenate([self._recent_g[keep], g])
        self._update()

    def _keep(self, t: FloatArray, a: FloatArray, g: FloatArray) -> None:
        rows = self._rows
        if rows.t_s and t[-1] - rows.t_s[0][0] > MAX_PROCEDURE_S:
            self._full = True
            return
        rows.t_s.append(t)
        rows.accel_mps2.append(a)
        rows.gyro_radps.append(g)
        rows.count += t.size
        self._gyro_measured = self._gyro_measured or bool(np.isfinite(g).all(axis=1).any())

    def _update(self) -> None:
        t = self._recent_t
        window = t >= t[-1] - HOLD_WINDOW_S
        a, g = self._recent_a[window], self._recent_g[window]
        if t[window].size < 3 or t[-1] - t[window][0] < 0.8 * HOLD_WINDOW_S:
            self._set_moving("", None)  # too few samples yet to judge
            return
        measured = bool(np.isfinite(g).all())
        still = window_is_still(a, g if measured else None)
        mean = a.mean(axis=0)
        face = face_of(mean) if np.all(np.isfinite(mean)) else None
        if not still:
            self._set_moving(self._why_moving(a, g if measured else None), face)
            return
        if face is None or _off_axis_deg(mean, face) > FACE_TOLERANCE_DEG:
            off = _off_axis_deg(mean, face) if face else math.nan
            self._set_moving(
                f"still, but between faces ({off:.0f} deg off the {face} axis): lay it flat "
                "on one face",
                None,
            )
            return
        if face != self._hold_face or not self._still:
            self._hold_face, self._hold_start_s = face, float(t[window][0])
        self._still, self._motion = True, ""
        self._hold_s = float(t[-1]) - self._hold_start_s
        if self._hold_s >= self.hold_needed_s and face not in self._done:
            self._done.append(face)

    def _set_moving(self, why: str, face: str | None) -> None:
        self._still, self._motion = False, why
        self._hold_face, self._hold_s = face, 0.0

    @staticmethod
    def _why_moving(a: FloatArray, g: FloatArray | None) -> str:
        spread = float(np.max(a.std(axis=0)))
        limit = HOLD_ACCEL_STD_MPS2
        text = f"moving: accelerometer varies by {spread:.2f} m/s^2 (still: < {limit:g})"
        if g is not None:
            rate = float(np.max(np.linalg.norm(g - np.median(g, axis=0), axis=1)))
            if rate >= HOLD_GYRO_RADPS:
                text = f"moving: turning at {rate:.2f} rad/s (still: < {HOLD_GYRO_RADPS:g})"
        return text

    # ------------------------------------------------------------------ reading

    def view(self) -> ProcedureView:
        rows = self._rows
        duration = float(rows.t_s[-1][-1] - rows.t_s[0][0]) if rows.t_s else 0.0
        remaining = [f for f in FACE_ORDER if f not in self._done]
        # the face it lies on, while not done yet, is the one to hold: say that one
        current = self._hold_face
        nxt = current if current in remaining else (remaining[0] if remaining else None)
        return ProcedureView(
            started=self.started,
            samples=rows.count,
            duration_s=duration,
            done=tuple(self._done),
            next_face=nxt,
            current_face=current,
            still=self._still,
            hold_s=self._hold_s,
            hold_needed_s=self.hold_needed_s,
            motion=self._motion,
            gyro_measured=self._gyro_measured,
            full=self._full,
        )

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Every kept row: t (s), accel (m/s^2), gyro (rad/s; NaN rows: not measured)."""
        rows = self._rows
        if not rows.t_s:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        return (
            np.concatenate(rows.t_s),
            np.concatenate(rows.accel_mps2),
            np.concatenate(rows.gyro_radps),
        )


def _off_axis_deg(mean_mps2: FloatArray, face: str) -> float:
    axis = "XYZ".index(face[1])
    sign = 1.0 if face[0] == "+" else -1.0
    cos = sign * float(mean_mps2[axis]) / float(np.linalg.norm(mean_mps2))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))
