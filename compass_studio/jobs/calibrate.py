"""The `calibrate` job: the calibration engine on a live raw stream or on a recording.

Owns `CalibrateOptions`, `CalibrateSummary`, `CalibrateIncomplete` and `run_calibrate`: collect
raw samples (a `StreamSession` with the raw stream on, or a raw recording read a chunk at a time,
`recording.RawRecordingReader`), feed them to the engine's `LiveCalibrator` in stream-time order,
take the final report, optionally write the calibration to the unit (write, read back, compare,
commit: `calibration.writeback`), export it (`calibration.calfile`) and store the record
(`calibration.records`), then return every figure; `summary_json()` is the `--json` object.
The live part runs on the CLI's one asyncio loop; refits run on the calibrator's worker thread.

Outcomes: the summary when everything asked was done (whatever the verdict);
`CalibrateIncomplete` (exit 1, carrying the summary) when `--write` was asked but nothing was
written, the calibration file could not be written, or the record could not be stored (the
calibration file is written before the record is stored, so a dead store loses nothing else);
`JobFailed` when the unit could not be reached; `BadInput` for bad input.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from compass_studio.calibration import ExpectedField, QualityReport, expected_field
from compass_studio.calibration.live import LiveCalibrator
from compass_studio.files.recording import DEFAULT_CHUNK_ROWS, RawRecordingReader, RecordingError
from compass_studio.jobs.common import (
    check_output,
    check_rate,
    check_report_path,
    run_ble,
    same_file,
)
from compass_studio.jobs.errors import BadInput, JobFailed
from protocol.scales import (
    MAG_SATURATION_UT,
)

if TYPE_CHECKING:
    from compass_studio.device.link import LinkSpec

__all__ = [
    "CalibrateIncomplete",
    "CalibrateOptions",
    "CalibrateSummary",
    "run_calibrate",
    "summary_json",
]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

FEED_CHUNK_S = 0.25
DEFAULT_SIM_SCENARIO = "figure-eight"
#: The live stream's rates (the unit's)


@dataclass(frozen=True)
class CalibrateOptions:
    """`link` for a live calibration, or `input` (a raw recording)."""

    link: LinkSpec | None = None
    input: Path | None = None
    address: str | None = None
    rate_hz: int = 50
    duration_s: float = 30.0
    timeout_s: float = 10.0
    location: tuple[float, float] | None = None  # (lat, lon) deg
    write: bool = False
    out: Path | None = None
    records_url: str | None = None  # None: COMPASS_STUDIO_RECORDS_URL, else local SQLite
    chunk_rows: int = DEFAULT_CHUNK_ROWS
    report_out: Path | None = None  # the QA report (PDF, and its CSV beside it)
    operator: str | None = None
    station: str | None = None
    note: str = ""


@dataclass(frozen=True)
class CalibrateSummary:
    report: QualityReport
    source: str
    samples: int = 0
    serial: int | None = None
    firmware: str | None = None
    write_asked: bool = False
    written: bool = False
    write_steps: tuple[tuple[str, bool, str], ...] = ()
    record_id: int | None = None
    exported: Path | None = None
    #: one line per thing asked that was not done (empty when all was done)
    failures: tuple[str, ...] = field(default_factory=tuple)
    #: the calibrator's kept raw samples (M x 3 uT), for the report's ellipsoid plots
    kept_mag_ut: FloatArray | None = field(default=None, compare=False)
    address: str | None = None
    unit_name: str | None = None
    qa_report: Path | None = None  # the QA report written (PDF)


class CalibrateIncomplete(JobFailed):
    """Not everything asked was done (see `summary.failures`); the summary is still valid."""

    def __init__(self, summary: CalibrateSummary) -> None:
        super().__init__("; ".join(summary.failures))
        self.summary = summary


def _feed_chunk(
    calibrator: LiveCalibrator,
    t_s: FloatArray,
    mag_ut: FloatArray,
    accel_mps2: FloatArray,
    *,
    last: bool,
) -> None:
    """Feed one chunk of the recording. The fit accumulates every sample as it is fed, so a
    chunk goes in whole and is fitted once (a refit per 0.25 s of it would only redo the
    same sums); the last one is fitted by the final refit only (that fit's centre would
    serve no later chunk)."""
    if t_s.size:
        calibrator.feed(mag_ut, accel_mps2, t_s, refit=not last)
        calibrator.wait()


def _calibrate_recording(
    options: CalibrateOptions, expected: ExpectedField | None
) -> CalibrateSummary:
    path = options.input
    if path is None:
        raise BadInput("calibrate needs --input RECORDING.csv or a unit")
    samples = 0
    try:
        with (
            RawRecordingReader(path, chunk_rows=options.chunk_rows) as reader,
            LiveCalibrator(expected=expected, saturation_ut=MAG_SATURATION_UT) as calibrator,
        ):
            for chunk in reader:
                # a chunk shorter than asked is the last (the reader fills every other one)
                last = len(chunk) < options.chunk_rows
                _feed_chunk(calibrator, chunk.t_s, chunk.mag_ut, chunk.accel_mps2, last=last)
                samples += len(chunk)
            report = final_report(calibrator)
            kept = calibrator.kept_samples().mag_ut.copy()
            metadata = dict(reader.metadata)
    except RecordingError as exc:
        raise BadInput(str(exc)) from None
    serial = None
    text = metadata.get("serial")
    if text:
        try:
            serial = int(text, 0)
        except ValueError:
            serial = None
    return CalibrateSummary(
        report=report,
        source=str(path),
        serial=serial,
        firmware=metadata.get("firmware"),
        samples=samples,
        kept_mag_ut=kept,
        address=metadata.get("address"),
        unit_name=metadata.get("unit"),
    )


def final_report(calibrator: LiveCalibrator) -> QualityReport:
    """The calibrator's last fit over every sample it kept (JobFailed if it has none)."""
    calibrator.wait()
    calibrator.refit_now()
    snap = calibrator.wait()
    if snap is None:
        raise JobFailed("the calibration engine produced no result")
    return snap.report


async def _calibrate_live(
    options: CalibrateOptions, spec: LinkSpec, expected: ExpectedField | None
) -> CalibrateSummary:
    from compass_studio.device.link import open_link
    from compass_studio.device.livedata import RawFeed
    from compass_studio.device.session import SessionState, StreamConfig, StreamSession
    from compass_studio.device.writeback import write_calibration

    rate = options.rate_hz
    calibrator = LiveCalibrator(expected=expected, saturation_ut=MAG_SATURATION_UT)
    try:
        async with open_link(spec) as link:
            session = StreamSession(link, capacity_s=max(30.0, 2 * FEED_CHUNK_S + 10))
            feed = RawFeed()  # the studio's feed: the same samples, the same stream times
            try:
                unit = await session.connect(options.address, timeout_s=options.timeout_s)
                status = await session.read_status()
                await session.start(StreamConfig(rate_hz=rate, raw=True))
                loop = asyncio.get_running_loop()
                t_end = loop.time() + options.duration_s
                n_samples = 0

                def drain(*, final: bool = False) -> int:
                    return feed.drain(session, calibrator, final=final)

                while loop.time() < t_end:
                    await asyncio.sleep(FEED_CHUNK_S)
                    n_samples += drain()
                await session.stop_reconnecting()
                if session.state is SessionState.STREAMING:
                    await session.stop()
                await asyncio.sleep(0.05)
                n_samples += drain(final=True)
                report = await loop.run_in_executor(None, final_report, calibrator)
                kept = calibrator.kept_samples().mag_ut.copy()
                summary = CalibrateSummary(
                    report=report,
                    source=f"{unit.name} ({unit.address}) on the {spec.description}",
                    serial=status.serial,
                    firmware=status.firmware_text,
                    samples=n_samples,
                    write_asked=options.write,
                    kept_mag_ut=kept,
                    address=unit.address,
                    unit_name=unit.name,
                )
                if options.write and report.accepted and report.fit is not None:
                    wb = await write_calibration(session.compass, report.fit.to_protocol)
                    summary = replace(
                        summary,
                        write_steps=tuple((s.name, s.ok, s.message) for s in wb.steps),
                        written=wb.ok,
                    )
                return summary
            finally:
                await session.close()
    finally:
        calibrator.close()


def _location_dict(options: CalibrateOptions) -> dict[str, float] | None:
    if options.location is None:
        return None
    lat, lon = options.location
    return {"lat_deg": lat, "lon_deg": lon, "alt_km": 0.1, "year": 2026.95}


def _num(value: float | None, digits: int = 6) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def summary_json(summary: CalibrateSummary) -> dict[str, Any]:
    """The --json object (the README's keys)."""
    report = summary.report
    f = report.figures
    fit = report.fit
    return {
        "verdict": report.verdict.value,
        "model": int(fit.model) if fit else None,
        "fit_error_pct": _num(f.fit_error_pct),
        "rms_uT": _num(f.rms_residual_ut),
        "gaps_pct": _num(f.gaps_pct),
        "variance_pct": _num(f.variance_pct),
        "wobble_pct": _num(f.wobble_pct),
        "field_uT": _num(f.field_ut),
        "hard_iron_uT": [_num(v) for v in fit.offset_ut] if fit else None,
        "soft_iron": [[_num(v, 8) for v in row] for row in fit.soft_iron_inverse] if fit else None,
        "written": summary.written,
        # the heading error this calibration is predicted to leave (95 % worst case, and RMS)
        "predicted_heading_error_deg": _num(f.predicted_heading_error_deg),
        "predicted_heading_rms_deg": _num(f.predicted_heading_rms_deg),
    }


def _check(options: CalibrateOptions) -> None:
    from compass_studio.files.records import RecordStoreError, check_url, default_url, sqlite_path

    if options.input is not None and options.write:
        raise BadInput("--write needs a unit (--sim, --hci or the OS stack), not --input")
    if options.input is None:
        check_rate(options.rate_hz)
    url = options.records_url or default_url()
    try:
        check_url(url)  # SQLAlchemy is imported only for URLs other than SQLite files
    except RecordStoreError:
        raise BadInput(f"--records {url}: not a database URL") from None
    database = sqlite_path(url)
    for option, path in (("--out", options.out), ("--report", options.report_out)):
        if path is not None:
            check_output(
                path, option=option, inputs=[("input", options.input), ("record store", database)]
            )
    if options.report_out is not None:
        check_report_path(options.report_out, [options.input, options.out, database])
    if options.input is not None and database is not None and same_file(options.input, database):
        raise BadInput(f"--input {options.input} is the record store {database}")


async def run_calibrate(options: CalibrateOptions) -> CalibrateSummary:
    """Calibrate (see the module docstring for the outcomes)."""
    _check(options)
    expected = expected_field(*options.location) if options.location else None
    if options.input is not None:
        summary = _calibrate_recording(options, expected)
    else:
        if options.link is None:
            raise BadInput("calibrate needs --input RECORDING.csv or a unit")
        summary = await run_ble(_calibrate_live(options, options.link, expected), options.link)
    failures: list[str] = []
    summary = _export(options, summary, failures)
    summary = _store(options, summary, failures)
    summary = _write_report(options, summary, failures)
    if options.write and not summary.written:
        failures.append(
            f"verdict {summary.report.verdict.value}: not written"
            if not summary.report.accepted
            else "write-back failed: " + "; ".join(m for _, ok, m in summary.write_steps if not ok)
        )
    summary = replace(summary, write_asked=options.write, failures=tuple(failures))
    if failures:
        raise CalibrateIncomplete(summary)
    return summary


def _export(
    options: CalibrateOptions, summary: CalibrateSummary, failures: list[str]
) -> CalibrateSummary:
    from compass_studio.files import calfile

    if options.out is None:
        return summary
    if summary.report.fit is None:
        log.warning("no fit to export to %s", options.out)
        return summary
    cal = calfile.CalibrationFile.from_report(
        summary.report,
        serial=summary.serial,
        firmware=summary.firmware,
        location=_location_dict(options),
    )
    try:
        calfile.save(cal, options.out)
    except OSError as exc:
        failures.append(f"cannot write {options.out}: {exc.strerror or exc}")
        return summary
    return replace(summary, exported=options.out)


def calibration_section(summary: CalibrateSummary, location: dict[str, float] | None) -> Any:
    """The QA report's calibration section (None when the run has no fit)."""
    from compass_studio.files import calfile
    from compass_studio.report import CalibrationSection

    if summary.report.fit is None:
        return None
    cal = calfile.CalibrationFile.from_report(
        summary.report, serial=summary.serial, firmware=summary.firmware, location=location
    )
    return CalibrationSection(
        calibration=cal,
        raw_ut=summary.kept_mag_ut,
        source=summary.source,
        written=summary.written if summary.write_asked else None,
        write_steps=summary.write_steps,
    )


def _write_report(
    options: CalibrateOptions, summary: CalibrateSummary, failures: list[str]
) -> CalibrateSummary:
    if options.report_out is None:
        return summary  # before the imports: the report's (reportlab, scipy) cost seconds
    import datetime as dt

    from compass_studio.report import QaReport, SiteSection, UnitIdentity, write_qa_report

    report = QaReport(
        unit=UnitIdentity(summary.unit_name, summary.serial, summary.firmware, summary.address),
        site=SiteSection.at(options.location, dt.datetime.now(dt.UTC).date()),
        operator=options.operator,
        station=options.station,
        calibration=calibration_section(
            replace(summary, write_asked=options.write), _location_dict(options)
        ),
        note=options.note,
    )
    try:
        write_qa_report(report, options.report_out)
    except OSError as exc:
        failures.append(f"cannot write {options.report_out}: {exc.strerror or exc}")
        return summary
    return replace(summary, qa_report=options.report_out)


def _store(
    options: CalibrateOptions, summary: CalibrateSummary, failures: list[str]
) -> CalibrateSummary:
    from compass_studio.files import records

    location = _location_dict(options)
    loc = (location["lat_deg"], location["lon_deg"], location["alt_km"]) if location else None
    record = records.record_from_report(
        summary.report,
        serial=summary.serial,
        firmware=summary.firmware,
        written=summary.written,
        location=loc,
        source=summary.source,
    )
    try:
        record_id = records.add_record(options.records_url, record)
    except records.RecordStoreError as exc:
        failures.append(f"the calibration record was not stored: {exc}")
        return summary
    return replace(summary, record_id=record_id)
