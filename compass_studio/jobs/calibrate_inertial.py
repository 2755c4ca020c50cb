"""The `calibrate --sensor accel|gyro` job: accelerometer or gyroscope calibration from the
still holds of a raw stream or a raw recording.

Owns `InertialOptions`, `InertialSummary`, `InertialIncomplete`, `run_calibrate_inertial`,
`summary_json` (the `--json` object), and the two steps the studio's guided procedure shares
with it: `calibrate_samples` (raw rows to a calibration) and `save_summary` (the file and the
record). The maths is `calibration.inertial` (holds, the
accelerometer's ellipsoid fit, the gyroscope's bias and noise); this job collects the samples
(a `StreamSession` with the raw stream on, or a raw recording read a chunk at a time), runs it,
exports the calibration file (`files.calfile.save_inertial`) and stores the record
(`files.records`, sensor and figures in the record's `sensor` and `inertial` columns).

`--write` (live only, and only for a good or acceptable verdict) writes the calibration to the
unit's compass_inertial_calibration (`device.writeback.write_inertial_calibration`: read,
write with the unit's other part kept, read back, compare, commit, status) before the link
closes.

Outcomes as for the magnetometer's job: the summary when everything asked was done (whatever
the verdict); `InertialIncomplete` (exit 1, carrying the summary) when `--write` was asked but
nothing was written, the calibration file could not be written or the record not stored;
`JobFailed` when the unit could not be reached; `BadInput` for bad input (`--write` with
`--input` among it).

Imports are lazy: numpy and the maths (`calibration.inertial`) load when a calibration runs, so
importing this module (the CLI's `--help`, argument errors) pays for neither.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from compass_studio.files.recording import DEFAULT_CHUNK_ROWS
from compass_studio.jobs.errors import BadInput, JobFailed
from protocol import STANDARD_GRAVITY_MPS2

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from compass_studio.calibration.inertial import AccelCalibration, GyroCalibration
    from compass_studio.device.link import LinkSpec
    from compass_studio.device.session import StreamSession

    FloatArray = npt.NDArray[np.float64]

__all__ = [
    "SENSORS",
    "InertialIncomplete",
    "InertialOptions",
    "InertialSummary",
    "calibrate_samples",
    "run_calibrate_inertial",
    "save_summary",
    "summary_json",
]

log = logging.getLogger(__name__)

SENSORS = ("accel", "gyro")
#: what the emulated unit does for each sensor unless `--scenario` says otherwise
DEFAULT_SIM_SCENARIO = "six-face"
FEED_CHUNK_S = 0.25


@dataclass(frozen=True)
class InertialOptions:
    """`link` for a live calibration, or `input` (a raw recording); `sensor` accel or gyro."""

    sensor: str
    link: LinkSpec | None = None
    input: Path | None = None
    address: str | None = None
    rate_hz: int = 50
    duration_s: float = 30.0
    timeout_s: float = 10.0
    location: tuple[float, float] | None = None  # (lat, lon) deg: the site's gravity
    write: bool = False
    out: Path | None = None
    records_url: str | None = None
    chunk_rows: int = DEFAULT_CHUNK_ROWS


@dataclass(frozen=True)
class InertialSummary:
    sensor: str
    source: str
    samples: int
    gravity_mps2: float
    accel: AccelCalibration | None = None
    gyro: GyroCalibration | None = None
    serial: int | None = None
    firmware: str | None = None
    record_id: int | None = None
    exported: Path | None = None
    failures: tuple[str, ...] = field(default_factory=tuple)
    write_asked: bool = False
    written: bool = False
    write_steps: tuple[tuple[str, bool, str], ...] = ()

    @property
    def accepted(self) -> bool:
        """Good enough to write to a unit (good or acceptable)."""
        return self.verdict in ("good", "acceptable")

    @property
    def verdict(self) -> str:
        cal = self.accel if self.sensor == "accel" else self.gyro
        return cal.verdict.value if cal is not None else "refused"

    @property
    def reasons(self) -> tuple[str, ...]:
        cal = self.accel if self.sensor == "accel" else self.gyro
        return cal.reasons if cal is not None else ()


class InertialIncomplete(JobFailed):
    """Not everything asked was done (see `summary.failures`); the summary is still valid."""

    def __init__(self, summary: InertialSummary) -> None:
        super().__init__("; ".join(summary.failures))
        self.summary = summary


def _num(value: float, digits: int = 6) -> float | None:
    return round(float(value), digits) if math.isfinite(value) else None


def figures_json(summary: InertialSummary) -> dict[str, Any]:
    """The sensor's figures (the `--json` keys without `written`), units in the names."""
    if summary.sensor == "accel":
        a = summary.accel
        assert a is not None
        return {
            "verdict": a.verdict.value,
            "bias_mps2": [_num(v) for v in a.bias_mps2],
            "scale": [[_num(v, 8) for v in row] for row in a.scale],
            "rms_mps2": _num(a.rms_mps2),
            "positions_seen": a.positions_seen,
            "faces": list(a.faces),
            "holds": a.holds,
            "model": a.model,
            "gravity_mps2": _num(summary.gravity_mps2),
        }
    g = summary.gyro
    assert g is not None
    return {
        "verdict": g.verdict.value,
        "bias_radps": [_num(v, 8) for v in g.bias_radps],
        "noise_radps": [_num(v, 8) for v in g.noise_radps],
        "still_s": _num(g.still_s, 3),
    }


def summary_json(summary: InertialSummary) -> dict[str, Any]:
    """The --json object: the sensor's figures, then `written` (the unit confirmed it)."""
    return {**figures_json(summary), "written": summary.written}


@dataclass
class _Samples:
    """Time, accelerometer and gyroscope rows gathered from chunks."""

    t_s: list[FloatArray] = field(default_factory=list)
    accel_mps2: list[FloatArray] = field(default_factory=list)
    gyro_radps: list[FloatArray] = field(default_factory=list)

    def add(self, t_s: FloatArray, accel_mps2: FloatArray, gyro_radps: FloatArray) -> None:
        import numpy as np

        self.t_s.append(np.asarray(t_s, dtype=np.float64))
        self.accel_mps2.append(np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3))
        self.gyro_radps.append(np.asarray(gyro_radps, dtype=np.float64).reshape(-1, 3))

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        import numpy as np

        if not self.t_s:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        return (
            np.concatenate(self.t_s),
            np.concatenate(self.accel_mps2),
            np.concatenate(self.gyro_radps),
        )


def calibrate_samples(
    sensor: str,
    t_s: FloatArray,
    accel_mps2: FloatArray,
    gyro_radps: FloatArray,
    gravity_mps2: float,
) -> tuple[AccelCalibration | None, GyroCalibration | None]:
    """`sensor`'s calibration from raw rows (gyro NaN rows: not measured), the holds found in
    them; any thread (the studio runs it on a worker). BadInput: gyro asked, none measured."""
    import numpy as np

    from compass_studio.calibration.inertial import calibrate_accel, calibrate_gyro, find_holds

    measured = np.all(np.isfinite(gyro_radps), axis=1)
    if sensor == "gyro" and not measured.any():
        raise BadInput("--sensor gyro: the recording has no gyroscope values")
    gyro_for_holds = gyro_radps if measured.all() else None  # a hold is still by its accel alone
    holds = find_holds(t_s, accel_mps2, gyro_for_holds)
    if sensor == "accel":
        return calibrate_accel(
            t_s, accel_mps2, gyro_for_holds, gravity_mps2=gravity_mps2, holds=holds
        ), None
    return None, calibrate_gyro(t_s, accel_mps2, gyro_radps, holds=holds)


def _calibrate(
    sensor: str, samples: _Samples, gravity_mps2: float
) -> tuple[AccelCalibration | None, GyroCalibration | None]:
    return calibrate_samples(sensor, *samples.arrays(), gravity_mps2)


def _from_recording(options: InertialOptions, gravity_mps2: float) -> InertialSummary:
    from compass_studio.files.recording import RawRecordingReader, RecordingError

    path = options.input
    assert path is not None
    samples = _Samples()
    n = 0
    try:
        with RawRecordingReader(path, chunk_rows=options.chunk_rows) as reader:
            for chunk in reader:
                samples.add(chunk.t_s, chunk.accel_mps2, chunk.gyro_radps)
                n += len(chunk)
            metadata = dict(reader.metadata)
    except RecordingError as exc:
        raise BadInput(str(exc)) from None
    accel, gyro = _calibrate(options.sensor, samples, gravity_mps2)
    serial = None
    try:
        serial = int(metadata["serial"], 0) if metadata.get("serial") else None
    except ValueError:
        serial = None
    return InertialSummary(
        sensor=options.sensor,
        source=str(path),
        samples=n,
        gravity_mps2=gravity_mps2,
        accel=accel,
        gyro=gyro,
        serial=serial,
        firmware=metadata.get("firmware"),
    )


async def _from_stream(
    options: InertialOptions, spec: LinkSpec, gravity_mps2: float
) -> InertialSummary:
    from compass_studio.device.link import open_link
    from compass_studio.device.reader import StreamReader
    from compass_studio.device.session import SessionState, StreamConfig, StreamSession

    rate = options.rate_hz
    samples = _Samples()
    async with open_link(spec) as link:
        session = StreamSession(link, capacity_s=max(30.0, 2 * FEED_CHUNK_S + 10))
        try:
            unit = await session.connect(options.address, timeout_s=options.timeout_s)
            status = await session.read_status()
            # the gyroscope runs (and its axes are in the raw frames) only with gyro-aided tilt
            await session.start(StreamConfig(rate_hz=rate, raw=True, gyro_tilt=True))
            loop = asyncio.get_running_loop()
            t_end = loop.time() + options.duration_s
            reader = StreamReader(session)
            n = 0

            def drain(*, final: bool = False) -> int:
                raw = reader.read(final=final).raw  # stream time by the one rule
                if len(raw):
                    samples.add(raw.t_s, raw.accel_mps2, raw.gyro_radps)  # gyro NaN: not measured
                return len(raw)

            while loop.time() < t_end:
                await asyncio.sleep(FEED_CHUNK_S)
                n += drain()
            await session.stop_reconnecting()
            if session.state is SessionState.STREAMING:
                await session.stop()
            await asyncio.sleep(0.05)
            n += drain(final=True)
            missed = reader.missed["raw"]
            if missed:
                log.warning("%d raw samples overwritten before they were read", missed)
            accel, gyro = _calibrate(options.sensor, samples, gravity_mps2)
            summary = InertialSummary(
                sensor=options.sensor,
                source=f"{unit.name} ({unit.address}) on the {spec.description}",
                samples=n,
                gravity_mps2=gravity_mps2,
                accel=accel,
                gyro=gyro,
                serial=status.serial,
                firmware=status.firmware_text,
                write_asked=options.write,
            )
            if options.write and summary.accepted:
                summary = await _write(session, summary)
            return summary
        finally:
            await session.close()


async def _write(session: StreamSession, summary: InertialSummary) -> InertialSummary:
    """Write the accepted calibration to the unit, on the session's connection."""
    from compass_studio.device.writeback import write_inertial_calibration

    cal = summary.accel if summary.sensor == "accel" else summary.gyro
    assert cal is not None
    report = await write_inertial_calibration(session.compass, cal)
    return replace(
        summary,
        write_steps=tuple((s.name, s.ok, s.message) for s in report.steps),
        written=report.ok,
    )


def _location_dict(options: InertialOptions) -> dict[str, float] | None:
    if options.location is None:
        return None
    lat, lon = options.location
    return {"lat_deg": lat, "lon_deg": lon, "alt_km": 0.1, "year": 2026.95}


def _check(options: InertialOptions) -> None:
    from compass_studio.files.records import RecordStoreError, check_url, default_url, sqlite_path
    from compass_studio.jobs.common import check_output, check_rate, same_file

    if options.sensor not in SENSORS:
        raise BadInput(f"--sensor {options.sensor}: one of mag, {', '.join(SENSORS)}")
    if options.write and options.input is not None:
        raise BadInput("--write needs a unit (--sim, --hci or the OS stack), not --input")
    if options.input is None:
        check_rate(options.rate_hz)
    url = options.records_url or default_url()
    try:
        check_url(url)  # SQLAlchemy is imported only for URLs other than SQLite files
    except RecordStoreError:
        raise BadInput(f"--records {url}: not a database URL") from None
    database = sqlite_path(url)
    if options.out is not None:
        check_output(
            options.out,
            option="--out",
            inputs=[("input", options.input), ("record store", database)],
        )
    if options.input is not None and database is not None and same_file(options.input, database):
        raise BadInput(f"--input {options.input} is the record store {database}")


async def run_calibrate_inertial(options: InertialOptions) -> InertialSummary:
    """Calibrate the accelerometer or the gyroscope (see the module docstring)."""
    from compass_studio.calibration.inertial import normal_gravity_mps2
    from compass_studio.jobs.common import run_ble

    _check(options)
    gravity = (
        normal_gravity_mps2(options.location[0], 0.1)
        if options.location is not None
        else STANDARD_GRAVITY_MPS2
    )
    if options.input is not None:
        summary = _from_recording(options, gravity)
    else:
        if options.link is None:
            raise BadInput("calibrate needs --input RECORDING.csv or a unit")
        summary = await run_ble(_from_stream(options, options.link, gravity), options.link)
    summary = save_summary(options, summary)
    if summary.failures:
        raise InertialIncomplete(summary)
    return summary


def save_summary(options: InertialOptions, summary: InertialSummary) -> InertialSummary:
    """Export the calibration file (`options.out`, if any) and store the record
    (`options.records_url`; None: the default store); blocking (the studio runs it on a
    worker). What failed (also a `--write` that did not write) is in the returned summary's
    `failures`."""
    failures: list[str] = []
    summary = _export(options, summary, failures)
    summary = _store(options, summary, failures)
    if options.write and not summary.written:
        failures.append(
            f"verdict {summary.verdict}: not written"
            if not summary.accepted
            else "write-back failed: " + "; ".join(m for _, ok, m in summary.write_steps if not ok)
        )
    return replace(summary, write_asked=options.write, failures=tuple(failures))


def _export(
    options: InertialOptions, summary: InertialSummary, failures: list[str]
) -> InertialSummary:
    from compass_studio.files import calfile

    if options.out is None:
        return summary
    cal = calfile.InertialCalibrationFile(
        sensor=summary.sensor,
        figures={**figures_json(summary), "reasons": "; ".join(summary.reasons) or None},
        serial=summary.serial,
        firmware=summary.firmware,
        location=_location_dict(options),
    )
    try:
        calfile.save_inertial(cal, options.out)
    except OSError as exc:
        failures.append(f"cannot write {options.out}: {exc.strerror or exc}")
        return summary
    return replace(summary, exported=options.out)


def _store(
    options: InertialOptions, summary: InertialSummary, failures: list[str]
) -> InertialSummary:
    import datetime as dt

    from compass_studio.files import records

    location = _location_dict(options)
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    record = records.CalibrationRecord(
        serial=summary.serial,
        firmware=summary.firmware,
        created=dt.datetime.now(dt.UTC),
        model=summary.accel.model if summary.accel is not None else 0,
        offset_ut=(0.0, 0.0, 0.0),
        soft_iron_inverse=identity,
        field_ut=None,
        fit_error_pct=None,
        rms_residual_ut=None,
        gaps_pct=None,
        variance_pct=None,
        wobble_pct=None,
        sample_count=summary.samples,
        verdict=summary.verdict,
        reasons="; ".join(summary.reasons),
        source=summary.source,
        lat_deg=location["lat_deg"] if location else None,
        lon_deg=location["lon_deg"] if location else None,
        alt_km=location["alt_km"] if location else None,
        written=summary.written,
        sensor=summary.sensor,
        inertial=json.dumps(figures_json(summary), separators=(",", ":"), allow_nan=False),
    )
    try:
        with records.RecordStore(options.records_url) as store:
            record_id = store.add(record)
    except records.RecordStoreError as exc:
        failures.append(f"the calibration record was not stored: {exc}")
        return summary
    return replace(summary, record_id=record_id)
