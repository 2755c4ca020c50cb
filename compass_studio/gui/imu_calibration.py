"""The studio's accelerometer and gyroscope calibration: the guided procedure fed from the raw
stream, the calibration computed when six faces are in (or when asked), saved to calibration
files and the record store, and written to the unit through an injected writer.

Owns `ImuCalibration` (a QObject the controller holds), `ImuResult` and the `InertialWriter`
seam. GUI thread (the qasync loop's): `feed_from()` runs in `StudioController.pump()` (every
0.1 s) and costs one `ImuProcedure.feed()`; the calibration (`jobs.calibrate_inertial.
calibrate_samples`, the CLI's own step) and the saving (`save_summary`, the CLI's file and
record) run on the loop's default executor, as the interference inspection does. Answers come
back as signals on the GUI thread.

Write to unit: the controller connects `device.writeback.write_inertial_calibration` (one sensor
at a time, wrapped by `per_sensor_writer`: the accelerometer, then the gyroscope) as `writer`;
tests may connect another. Without a writer `write()` refuses with a message and the panel
shows its button disabled. The records say whether the unit holds them: a Save after a confirmed
write stores the sensor's record written, a confirmed write marks the records saved before it.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6.QtCore import QObject, Signal

from compass_studio.calibration.inertial import (
    AccelCalibration,
    GyroCalibration,
    normal_gravity_mps2,
)
from compass_studio.gui.imu_procedure import ImuProcedure
from compass_studio.jobs.errors import BadInput
from protocol import STANDARD_GRAVITY_MPS2

if TYPE_CHECKING:
    from compass_studio.device.livedata import RawFeed
    from compass_studio.jobs.calibrate_inertial import InertialSummary

__all__ = [
    "ImuCalibration",
    "ImuResult",
    "ImuWriteAnswer",
    "InertialWriter",
    "SensorWriteFn",
    "per_sensor_writer",
    "save_paths",
]

log = logging.getLogger(__name__)

GYRO_NOT_MEASURED = (
    "the gyroscope was not measured: stream with the fused or gyro-aided tilt (its axes are in "
    "the raw stream only then)"
)


@dataclass(frozen=True)
class ImuResult:
    """One computed calibration: the accelerometer's, and the gyroscope's when it was measured
    (None, with `gyro_problem` saying why, when not)."""

    accel: AccelCalibration
    gyro: GyroCalibration | None
    gyro_problem: str
    samples: int
    duration_s: float
    gravity_mps2: float
    source: str
    serial: int | None
    firmware: str | None
    site: tuple[float, float] | None


#: what the controller is given to write a result to the connected unit; its answer (any
#: object; one with a false `ok` counts as failed, its `summary()` or `str()` is shown) or an
#: exception
InertialWriter = Callable[[ImuResult], Awaitable[Any]]
#: a client function writing one sensor's calibration: (the unit's client, the calibration)
#: -> a write-back report (`ok`, `summary()`), as `write_inertial_calibration(client, cal)`
SensorWriteFn = Callable[[Any, AccelCalibration | GyroCalibration], Awaitable[Any]]


def _answer_text(answer: Any) -> str:
    summary = getattr(answer, "summary", None)
    return str(summary() if callable(summary) else answer)


@dataclass(frozen=True)
class ImuWriteAnswer:
    """Each sensor's write-back report, in the order written (the first failure ends it)."""

    reports: tuple[tuple[str, Any], ...]

    @property
    def ok(self) -> bool:
        return bool(self.reports) and all(bool(getattr(r, "ok", True)) for _, r in self.reports)

    def __str__(self) -> str:
        return "; ".join(f"{sensor}: {_answer_text(r)}" for sensor, r in self.reports)


def per_sensor_writer(write_one: SensorWriteFn, client_of: Callable[[], Any]) -> InertialWriter:
    """An `InertialWriter` from a one-sensor client function: the accelerometer's calibration,
    then (when it was written and the gyroscope was measured) the gyroscope's, each on
    `client_of()` (the connected unit's client when the write starts)."""

    async def write(result: ImuResult) -> ImuWriteAnswer:
        client = client_of()
        reports: list[tuple[str, Any]] = []
        for sensor, cal in (("accel", result.accel), ("gyro", result.gyro)):
            if cal is None:
                continue
            report = await write_one(client, cal)
            reports.append((sensor, report))
            if not getattr(report, "ok", True):
                break
        return ImuWriteAnswer(tuple(reports))

    return write


def save_paths(path: Path) -> tuple[Path, Path]:
    """The accelerometer's and the gyroscope's files for the name the technician chose
    (`imu.json` -> `imu-accel.json`, `imu-gyro.json`): the CLI writes one sensor per file."""
    suffix = path.suffix or ".json"
    return (
        path.with_name(f"{path.stem}-accel{suffix}"),
        path.with_name(f"{path.stem}-gyro{suffix}"),
    )


def _compute(
    t_s: Any, accel: Any, gyro: Any, gravity_mps2: float
) -> tuple[AccelCalibration, GyroCalibration | None, str]:
    """Both calibrations with the CLI's step (worker thread)."""
    from compass_studio.jobs.calibrate_inertial import calibrate_samples

    cal_a, _ = calibrate_samples("accel", t_s, accel, gyro, gravity_mps2)
    assert cal_a is not None
    try:
        _, cal_g = calibrate_samples("gyro", t_s, accel, gyro, gravity_mps2)
    except BadInput:
        return cal_a, None, GYRO_NOT_MEASURED
    return cal_a, cal_g, ""


def _summaries(result: ImuResult, written: frozenset[str]) -> list[InertialSummary]:
    from compass_studio.jobs.calibrate_inertial import InertialSummary

    common: dict[str, Any] = {
        "source": result.source,
        "samples": result.samples,
        "gravity_mps2": result.gravity_mps2,
        "serial": result.serial,
        "firmware": result.firmware,
    }
    out = [
        InertialSummary(sensor="accel", accel=result.accel, written="accel" in written, **common)
    ]
    if result.gyro is not None:
        out.append(
            InertialSummary(sensor="gyro", gyro=result.gyro, written="gyro" in written, **common)
        )
    return out


def _save(result: ImuResult, path: Path, written: frozenset[str]) -> list[InertialSummary]:
    """Each sensor's file and record, as `calibrate --sensor accel|gyro --out` (worker); the
    records of the sensors in `written` (confirmed on the unit already) say so."""
    from compass_studio.jobs.calibrate_inertial import InertialOptions, save_summary

    accel_path, gyro_path = save_paths(path)
    saved = []
    for summary in _summaries(result, written):
        out = accel_path if summary.sensor == "accel" else gyro_path
        options = InertialOptions(sensor=summary.sensor, out=out, location=result.site)
        saved.append(save_summary(options, summary))
    return saved


def _mark_written(record_ids: list[int]) -> None:
    """The saved records of a result the unit has since confirmed (worker; the default store,
    where `_save` puts them)."""
    from compass_studio.files.records import RecordStore

    with RecordStore(None) as store:
        for record_id in record_ids:
            store.mark_written(record_id)


class ImuCalibration(QObject):
    """See the module docstring. `context` gives the unit and site when a result is made:
    a callable returning (source text, serial, firmware, site)."""

    sig_changed = Signal()  # procedure started or stopped, result cleared
    sig_writer_changed = Signal(bool)  # a writer is connected (True) or not
    sig_result = Signal(object)  # ImuResult
    sig_saved = Signal(object)  # list[InertialSummary] (each with `exported`, `record_id`)
    sig_written = Signal(bool, str)  # ok, what the writer answered
    sig_message = Signal(str, str)  # (level "info" | "error", text)

    def __init__(
        self,
        context: Callable[[], tuple[str, int | None, str | None, tuple[float, float] | None]],
        parent: QObject | None = None,
    ) -> None:
        super().__init__(parent)
        self.procedure = ImuProcedure()
        self.result: ImuResult | None = None
        #: writes a result to the connected unit; None: no writer connected (button disabled)
        self.writer: InertialWriter | None = None
        self._context = context
        self._computing: asyncio.Future[Any] | None = None
        self._auto_done = False  # the six-face result was computed once on its own
        #: of the current result: the sensors the unit confirmed, the records saved (sensor: id)
        self._written: set[str] = set()
        self._record_ids: dict[str, int] = {}

    # ------------------------------------------------------------------ procedure

    def start(self) -> None:
        """Begin the procedure (again): what was fed and computed before is forgotten."""
        self.procedure.start()
        self._set_result(None)
        self._auto_done = False
        self.sig_changed.emit()

    def stop(self) -> None:
        self.procedure.stop()
        self._set_result(None)
        self._auto_done = False
        self.sig_changed.emit()

    def _set_result(self, result: ImuResult | None) -> None:
        self.result = result
        self._written, self._record_ids = set(), {}

    def feed_from(self, feed: RawFeed, fed: int) -> None:
        """The `fed` rows `feed` just took in (its kept window holds them); computes on its own
        once every face is done."""
        if not self.procedure.started or fed <= 0:
            return
        self.procedure.feed(
            feed.recent_t_s.latest(fed)[:, 0],
            feed.recent_accel_mps2.latest(fed),
            feed.recent_gyro_radps.latest(fed),
        )
        if not self._auto_done and self.procedure.view().complete:
            self._auto_done = True
            self.compute()

    @property
    def computing(self) -> bool:
        return self._computing is not None and not self._computing.done()

    def compute(self) -> asyncio.Future[Any] | None:
        """Compute the calibration of everything fed so far on the executor (None: nothing to
        compute, or a computation runs)."""
        view = self.procedure.view()
        if self.computing or view.samples == 0:
            return None
        source, serial, firmware, site = self._context()
        gravity = normal_gravity_mps2(site[0], 0.1) if site else STANDARD_GRAVITY_MPS2
        t_s, accel, gyro = self.procedure.arrays()
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(None, _compute, t_s, accel, gyro, gravity)
        self._computing = fut

        def done(f: asyncio.Future[Any]) -> None:
            if f.cancelled():
                return
            if f.exception() is not None:
                log.warning("IMU calibration failed: %s", f.exception())
                self.sig_message.emit("error", f"IMU calibration failed: {f.exception()}")
                return
            cal_a, cal_g, problem = f.result()
            result = ImuResult(
                cal_a, cal_g, problem, view.samples, view.duration_s, gravity, source, serial,
                firmware, site,
            )  # fmt: skip
            self._set_result(result)
            self.sig_result.emit(result)

        fut.add_done_callback(done)
        return fut

    # ------------------------------------------------------------------ save and write

    def set_writer(self, writer: InertialWriter | None) -> None:
        self.writer = writer
        self.sig_writer_changed.emit(writer is not None)

    async def save(self, path: Path) -> list[InertialSummary] | None:
        """The result's calibration files (`save_paths(path)`) and records (executor)."""
        result = self.result
        if result is None:
            self.sig_message.emit("error", "nothing to save: compute the IMU calibration first")
            return None
        loop = asyncio.get_running_loop()
        try:
            saved: list[InertialSummary] = await loop.run_in_executor(
                None, _save, result, path, frozenset(self._written)
            )
        except Exception as exc:
            log.exception("saving the IMU calibration failed")
            self.sig_message.emit("error", f"IMU calibration not saved: {exc}")
            return None
        if self.result is result:
            self._record_ids.update({s.sensor: s.record_id for s in saved if s.record_id})
        failures = [f for s in saved for f in s.failures]
        done = [
            f"{s.sensor} to {s.exported}" + (f" (record #{s.record_id})" if s.record_id else "")
            for s in saved
            if s.exported is not None
        ]
        if failures:
            self.sig_message.emit("error", "IMU calibration: " + "; ".join(failures))
        if done:
            self.sig_message.emit("info", "IMU calibration saved: " + "; ".join(done))
        self.sig_saved.emit(saved)
        return saved

    async def write(self, connected: bool) -> bool:
        """Write the result to the unit through `writer`; False (and a message) if it cannot."""
        result, writer = self.result, self.writer
        problem = ""
        if writer is None:
            problem = "no writer for the IMU calibration is connected"
        elif result is None:
            problem = "nothing to write: compute the IMU calibration first"
        elif not connected:
            problem = "connect to a unit first: the calibration is written over BLE"
        if problem or writer is None or result is None:
            self.sig_message.emit("error", f"IMU calibration not written: {problem}")
            return False
        try:
            answer = await writer(result)
        except Exception as exc:  # noqa: BLE001 - the writer's failure is the technician's news
            log.warning("IMU calibration write failed: %s", exc)
            self.sig_written.emit(False, str(exc) or type(exc).__name__)
            self.sig_message.emit("error", f"IMU calibration not written: {exc}")
            return False
        ok = bool(getattr(answer, "ok", True))
        text = _answer_text(answer) if answer is not None else "written"
        if self.result is result:
            text += await self._record_written(answer)
        self.sig_written.emit(ok, text)
        self.sig_message.emit(
            "info" if ok else "error",
            f"IMU calibration {'written' if ok else 'not written'}: {text}",
        )
        return ok

    async def _record_written(self, answer: Any) -> str:
        """Note the sensors the unit confirmed, and mark their saved records written; what to
        add to the answer's text if the records could not be marked."""
        reports = getattr(answer, "reports", None)
        if reports is None:  # one answer for the whole result
            sensors = {"accel", "gyro"} if bool(getattr(answer, "ok", True)) else set()
        else:
            sensors = {sensor for sensor, r in reports if bool(getattr(r, "ok", True))}
        self._written |= sensors
        ids = [self._record_ids[s] for s in sorted(sensors) if s in self._record_ids]
        if not ids:
            return ""
        from compass_studio.files.records import RecordStoreError

        try:
            await asyncio.get_running_loop().run_in_executor(None, _mark_written, ids)
        except RecordStoreError as exc:
            return f"; the saved records could not be marked written: {exc}"
        return ""
