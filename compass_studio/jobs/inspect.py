"""The `inspect` job: magnetic interference over a whole session, for QA.

Owns `InspectOptions`, `InspectSummary`, `run_inspect`, `summary_json()` and `write_segments_csv`,
and for `inspect --all` (`jobs/inspect_all.py`) `inspect_on_link` (one unit's live inspection on
a link that is already open) and `write_outputs`.
The samples come from a raw recording (read a chunk at a time; the samples are kept as float32,
40 bytes each, for the one inspection at the end) or a live raw stream with the gyroscope on
(`--sim`, `--hci`, the OS stack) for `duration_s`, with the unit's status read once a second.

The calibration: a `CAL.json`, or `auto`: the unit's stored calibration (live), else a fit of
the session itself when the calibration engine accepts one, else none (a unit that was not
turned: raw field, deviations against the session's median |B|). Deviations are against the
unit's own undisturbed field (the calibration's B) and the session's baseline dip
(`calibration.interference`), merged into one history (`calibration.interference_history`)
with the unit's own interference flag; the World Magnetic Model at the site (`location`, else
the recording's `# location:`) on the session's date is reported beside them.

Outcomes: the summary (verdict clean or flagged, either way); `JobFailed` (exit 1) when no
unit or link, or an output cannot be written; `BadInput` (exit 2) for a bad recording,
calibration file or option. Live parts run on the CLI's one asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.interference import (
    DIP_TOLERANCE_DEG,
    FIELD_TOLERANCE_UT,
    CalibrationLike,
    inspect_interference,
)
from compass_studio.calibration.interference_history import HistorySegment, InterferenceHistory
from compass_studio.device.link import LinkSpec
from compass_studio.files.recording import (
    DEFAULT_CHUNK_ROWS,
    RawRecordingReader,
    RecordingError,
    atomic_open,
)
from compass_studio.files.site import RecordingSite, recording_site
from compass_studio.jobs.common import (
    check_output,
    check_rate,
    check_report_path,
    run_ble,
    write_failed,
)
from compass_studio.jobs.errors import BadInput, JobFailed

__all__ = [
    "SEGMENT_COLUMNS",
    "InspectOptions",
    "InspectSummary",
    "InspectionIncomplete",
    "LinkLostAtEnd",
    "check_options",
    "inspect_on_link",
    "run_inspect",
    "summary_json",
    "write_outputs",
    "write_segments_csv",
]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: The columns of `--csv` (one row per segment) and the keys of each JSON segment.
SEGMENT_COLUMNS = ("start_s", "end_s", "field_dev_uT_max", "dip_dev_deg_max", "kind")
#: At most this many points of |B| and dip are kept for the report's plots.
TRACE_POINTS = 4000
FEED_PERIOD_S = 0.25
STATUS_PERIOD_S = 1.0


@dataclass(frozen=True)
class InspectOptions:
    """`link` for a live inspection, or `input` (a raw recording)."""

    link: LinkSpec | None = None
    input: Path | None = None
    address: str | None = None
    calibration: str = "auto"  # auto | CAL.json
    duration_s: float = 30.0
    rate_hz: int = 50
    timeout_s: float = 10.0
    location: tuple[float, float] | None = None
    csv_out: Path | None = None
    chunk_rows: int = DEFAULT_CHUNK_ROWS
    report_out: Path | None = None  # the QA report (PDF, and its CSV beside it)
    operator: str | None = None
    station: str | None = None
    note: str = ""


@dataclass(frozen=True)
class Trace:
    """|B| and dip for plots, decimated to at most TRACE_POINTS (NaN dip: not still)."""

    t_s: FloatArray
    field_ut: FloatArray
    dip_deg: FloatArray


@dataclass(frozen=True)
class InspectSummary:
    source: str
    samples: int
    duration_s: float
    segments: tuple[HistorySegment, ...]
    flagged_pct: float
    field_ut_median: float | None
    dip_deg_median: float | None
    baseline_field_ut: float
    baseline_dip_deg: float | None
    calibration: str  # where the calibration came from, in words
    site: RecordingSite
    expected_field_ut: float | None = None  # the World Magnetic Model's, beside
    expected_dip_deg: float | None = None
    model_name: str | None = None
    field_tolerance_ut: float = FIELD_TOLERANCE_UT
    dip_tolerance_deg: float = DIP_TOLERANCE_DEG
    serial: int | None = None
    firmware: str | None = None
    address: str | None = None
    unit_name: str | None = None
    trace: Trace | None = None
    csv_out: Path | None = None
    report: Path | None = None
    unit_flag_reads: int = 0
    #: live only: the raw samples the session received and counted lost
    received: int | None = None
    lost: int | None = None
    #: live only: the link was down when the session's time was over (the inspection covers
    #: what arrived before; the job then fails with `InspectionIncomplete`, all printed)
    link_lost_at_end: bool = False
    #: the calibration used, as a file (None: the raw field) and the session's samples when the
    #: calibration is a fit of them (for the report's ellipsoid plots)
    calibration_file: Any = None
    calibration_samples_ut: FloatArray | None = field(default=None, compare=False)
    started: dt.datetime = field(default_factory=lambda: dt.datetime.now(dt.UTC))

    @property
    def verdict(self) -> str:
        return "flagged" if self.segments else "clean"


# --------------------------------------------------------------------------------------------
# the samples


class _Samples:
    """Samples kept until the inspection: t_s as float64, mag, accel and gyro as float32."""

    def __init__(self) -> None:
        self._times: list[FloatArray] = []
        self._values: list[npt.NDArray[np.float32]] = []
        self.count = 0

    def add(self, t_s: FloatArray, mag: FloatArray, accel: FloatArray, gyro: FloatArray) -> None:
        if len(t_s):
            self._times.append(np.asarray(t_s, dtype=np.float64))
            self._values.append(np.column_stack([mag, accel, gyro]).astype(np.float32))
            self.count += len(t_s)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        if not self._times:
            empty = np.zeros((0, 3))
            return np.zeros(0), empty, empty, empty
        values = np.concatenate(self._values).astype(np.float64)
        return np.concatenate(self._times), values[:, 0:3], values[:, 3:6], values[:, 6:9]


def _recording_samples(options: InspectOptions, path: Path) -> tuple[_Samples, dict[str, str],
                                                                      dict[str, int]]:  # fmt: skip
    samples = _Samples()
    try:
        with RawRecordingReader(path, chunk_rows=options.chunk_rows) as reader:
            for chunk in reader:
                samples.add(chunk.t_s, chunk.mag_ut, chunk.accel_mps2, chunk.gyro_radps)
            return samples, dict(reader.metadata), dict(reader.metadata_lines)
    except RecordingError as exc:
        raise BadInput(str(exc)) from None


# --------------------------------------------------------------------------------------------
# the calibration


@dataclass(frozen=True)
class _Calibration:
    """What the field is corrected with (None: the raw field), where it came from, and its
    file form for the report (None: not a calibration file's worth)."""

    value: CalibrationLike | None
    source: str
    as_file: Any = None
    of_session: bool = False


def _calibration_file(text: str) -> _Calibration:
    from compass_studio.jobs.write_saved import load_saved

    cal = load_saved(Path(text))
    return _Calibration(
        cal, f"{text} (model {int(cal.model)}, field {cal.field_ut:.2f} uT)", as_file=cal
    )


def _fit_for_inspection(report: Any) -> bool:
    """An accepted fit, or one refused only as a partial arc whose field is pinned well below
    the tolerance the inspection flags at: a session with interference in it makes its noise
    look correlated, which widens the heading's prediction past a write's limits (rightly: such
    a fit is degrees off in heading) while its |B| stays good enough to inspect against."""
    if report.accepted:
        return True
    field_error_ut = report.figures.predicted_field_error_ut
    refusals = {r.code for r in report.reasons if r.refuses}
    return (
        refusals <= {"partial_arc"}
        and field_error_ut is not None
        and field_error_ut < FIELD_TOLERANCE_UT
    )


def _fit_of_session(
    t: FloatArray, mag: FloatArray, accel: FloatArray, expected_field_ut: float | None
) -> _Calibration:
    from compass_studio.calibration import ExpectedField
    from compass_studio.calibration.live import LiveCalibrator
    from protocol.scales import MAG_SATURATION_UT

    expected = None if expected_field_ut is None else ExpectedField(expected_field_ut)
    with LiveCalibrator(expected=expected, saturation_ut=MAG_SATURATION_UT) as calibrator:
        if len(t):
            calibrator.feed(mag, accel, t)
        calibrator.wait()
        calibrator.refit_now()
        snap = calibrator.wait()
    report = None if snap is None else snap.report
    if report is not None and report.fit is not None and _fit_for_inspection(report):
        from compass_studio.files.calfile import CalibrationFile

        fit = report.fit
        verdict = report.verdict.value
        if not report.accepted:
            field_error_ut = report.figures.predicted_field_error_ut or 0.0
            verdict += f" for writing, its |B| within {field_error_ut:.1f} uT at 95 %"
        return _Calibration(
            fit,
            f"a fit of this session (model {int(fit.model)}, {verdict}, "
            f"field {fit.field_ut:.2f} uT)",
            as_file=CalibrationFile.from_report(report),
            of_session=True,
        )
    why = "; ".join(r.message for r in report.reasons) if report is not None else "no fit"
    return _Calibration(
        None,
        f"none: no stored calibration and no accepted fit of this session ({why}); "
        "deviations against the session's median raw |B|",
    )


# --------------------------------------------------------------------------------------------
# the inspection


def _decimated(t: FloatArray, field_ut: FloatArray, dip_deg: FloatArray) -> Trace:
    step = max(1, math.ceil(len(t) / TRACE_POINTS))
    return Trace(t[::step].copy(), field_ut[::step].copy(), dip_deg[::step].copy())


def _median(values: npt.ArrayLike) -> float | None:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else None


def _analyse(
    t: FloatArray,
    mag: FloatArray,
    accel: FloatArray,
    gyro: FloatArray,
    calibration: _Calibration,
    unit_flags: list[tuple[float, float]],
) -> tuple[InterferenceHistory, Any]:
    if len(t) < 2:
        raise BadInput("too few samples to inspect (at least 2)")
    has_gyro = bool(np.isfinite(gyro).all(axis=1).any())
    report = inspect_interference(
        t,
        mag,
        # the dip of a raw field is the board's hard iron's: measurable only once corrected
        accel if calibration.value is not None else None,
        gyro_radps=gyro if has_gyro else None,
        calibration=calibration.value,
        field_tolerance_ut=FIELD_TOLERANCE_UT,
        dip_tolerance_deg=DIP_TOLERANCE_DEG,
    )
    history = InterferenceHistory(
        field_tolerance_ut=FIELD_TOLERANCE_UT, dip_tolerance_deg=DIP_TOLERANCE_DEG
    )
    history.add_report(report)
    for start, end in unit_flags:
        history.add_unit_flag(start, end)
    return history, report


def _summarise(
    *,
    source: str,
    samples: _Samples,
    calibration: _Calibration,
    site: RecordingSite,
    unit_flags: list[tuple[float, float]],
    serial: int | None = None,
    firmware: str | None = None,
    address: str | None = None,
    unit_name: str | None = None,
) -> InspectSummary:
    from compass_studio.calibration.expected import expected_field
    from compass_studio.calibration.wmm import decimal_year

    t, mag, accel, gyro = samples.arrays()
    history, report = _analyse(t, mag, accel, gyro, calibration, unit_flags)
    wmm = None
    if site.location is not None:
        wmm = expected_field(site.location[0], site.location[1], 0.1, decimal_year(site.date))
    return InspectSummary(
        source=source,
        samples=samples.count,
        duration_s=float(t[-1] - t[0]),
        segments=history.segments,
        flagged_pct=history.flagged_pct,
        field_ut_median=_median(report.field_ut),
        dip_deg_median=_median(report.dip_deg),
        baseline_field_ut=report.expected_field_ut,
        baseline_dip_deg=report.expected_dip_deg,
        calibration=calibration.source,
        site=site,
        expected_field_ut=None if wmm is None else wmm.intensity_ut,
        expected_dip_deg=None if wmm is None else wmm.inclination_deg,
        model_name=None if wmm is None else wmm.model_name,
        serial=serial,
        firmware=firmware,
        address=address,
        unit_name=unit_name,
        trace=_decimated(report.t_s, report.field_ut, report.dip_deg),
        unit_flag_reads=len(unit_flags),
        calibration_file=calibration.as_file,
        calibration_samples_ut=mag[:: max(1, math.ceil(len(mag) / 1500))].copy()
        if calibration.of_session
        else None,
    )


def _serial(text: str | None) -> int | None:
    try:
        return int(text, 0) if text else None
    except ValueError:
        return None


def _inspect_recording(options: InspectOptions, path: Path) -> InspectSummary:
    samples, metadata, lines = _recording_samples(options, path)
    try:
        site = recording_site(path, metadata, lines, location=options.location)
    except RecordingError as exc:
        raise BadInput(str(exc)) from None
    t, mag, accel, _ = samples.arrays()
    if options.calibration == "auto":
        calibration = _fit_of_session(t, mag, accel, _wmm_field(site))
    else:
        calibration = _calibration_file(options.calibration)
    return _summarise(
        source=str(path),
        samples=samples,
        calibration=calibration,
        site=site,
        unit_flags=[],
        serial=_serial(metadata.get("serial")),
        firmware=metadata.get("firmware"),
        address=metadata.get("address"),
        unit_name=metadata.get("unit"),
    )


def _wmm_field(site: RecordingSite) -> float | None:
    from compass_studio.calibration.expected import expected_field
    from compass_studio.calibration.wmm import decimal_year

    if site.location is None:
        return None
    lat, lon = site.location
    return expected_field(lat, lon, 0.1, decimal_year(site.date)).intensity_ut


async def _inspect_live(options: InspectOptions, spec: LinkSpec) -> InspectSummary:
    from compass_studio.device.link import open_link

    async with open_link(spec) as link:
        return await inspect_on_link(link, options)


class InspectionIncomplete(JobFailed):
    """The link was lost and had not come back at the end: `summary` inspects what arrived."""

    def __init__(self, summary: InspectSummary) -> None:
        super().__init__(
            f"the link was lost and had not come back at the end: the inspection covers the "
            f"{summary.samples} samples ({summary.duration_s:.1f} s) that arrived"
        )
        self.summary = summary


class LinkLostAtEnd(JobFailed):
    """With `require_link_at_end`: the link was down when the inspection's time was over."""

    def __init__(self, received: int, lost: int) -> None:
        super().__init__("the link was lost and had not come back at the end")
        self.received = received
        self.lost = lost


@dataclass(frozen=True)
class _Capture:
    """What one live session collected, for the inspection after it."""

    samples: _Samples
    flagged_reads: list[float]  # stream times of status reads with the unit's flag
    started: dt.datetime
    unit: Any  # FoundUnit
    status: Any  # protocol.Status at the start
    stored: Any  # protocol.Calibration | None: the unit's stored calibration (auto)
    received: int
    lost: int
    link_down_at_end: bool


async def inspect_on_link(
    link: Any,
    options: InspectOptions,
    *,
    connect_lock: asyncio.Lock | None = None,
    require_link_at_end: bool = False,
    on_serial: Callable[[int], None] | None = None,
) -> InspectSummary:
    """The live inspection of one unit (`options.address`, else the first found) on an open
    link; the analysis after the stream runs on a worker thread (other units may stream on).

    `connect_lock`: held while connecting (one connection at a time on a shared controller);
    `on_serial`: told the unit's serial once its status is read; `require_link_at_end`: raise
    `LinkLostAtEnd` instead of inspecting what arrived when the link is down at the end.
    Raises the link's and session's errors; `run_ble` maps them."""
    capture = await _capture(link, options, connect_lock, on_serial)
    if require_link_at_end and capture.link_down_at_end:
        raise LinkLostAtEnd(capture.received, capture.lost)
    if capture.samples.count < 2:
        raise JobFailed(
            f"no raw samples arrived from {capture.unit.name} in {options.duration_s:g} s"
        )
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(
        None, _inspect_capture, capture, options, link.spec.description
    )


async def _capture(
    link: Any,
    options: InspectOptions,
    connect_lock: asyncio.Lock | None,
    on_serial: Callable[[int], None] | None,
) -> _Capture:
    from compass_studio.device.reader import StreamReader
    from compass_studio.device.session import SessionState, StreamConfig, StreamSession
    from protocol import Calibration, CalibrationState, StatusFlags

    rate = options.rate_hz
    samples = _Samples()
    flagged_reads: list[float] = []  # stream times of status reads with the unit's flag
    started = dt.datetime.now(dt.UTC)
    session_link = link if options.address is None else link.for_unit(options.address)
    session = StreamSession(session_link, capacity_s=max(30.0, 4 * FEED_PERIOD_S + 10))
    try:
        async with connect_lock or contextlib.nullcontext():
            unit = await session.connect(options.address, timeout_s=options.timeout_s)
        status = await session.read_status()
        if on_serial is not None:
            on_serial(status.serial)
        stored: Calibration | None = None
        if options.calibration == "auto" and status.calibration_state in (
            CalibrationState.STORED,
            CalibrationState.STORED_AND_RUNTIME,
        ):
            stored = await session.client.read_calibration()
        await session.start(StreamConfig(rate_hz=rate, raw=True, gyro_tilt=True))
        loop = asyncio.get_running_loop()
        t_end = loop.time() + options.duration_s
        next_status = loop.time() + STATUS_PERIOD_S
        reader = StreamReader(session)
        last_t = 0.0

        def drain(*, final: bool = False) -> None:
            nonlocal last_t
            raw = reader.read(final=final).raw
            if len(raw):
                samples.add(raw.t_s, raw.mag_ut, raw.accel_mps2, raw.gyro_radps)
                last_t = float(raw.t_s[-1])

        while loop.time() < t_end:
            await asyncio.sleep(FEED_PERIOD_S)
            drain()
            if loop.time() >= next_status and session.state is SessionState.STREAMING:
                next_status += STATUS_PERIOD_S
                read = await _status_or_none(session)
                if read is not None and read.flags & StatusFlags.INTERFERENCE:
                    flagged_reads.append(last_t)
        link_down = bool(session.outages) and session.outages[-1][1] is None
        await session.stop_reconnecting()
        if session.state is SessionState.STREAMING:
            await session.stop()
        await asyncio.sleep(0.1)
        drain(final=True)
        stats = session.stats()
    finally:
        await session.close()
    return _Capture(
        samples, flagged_reads, started, unit, status, stored,
        received=stats.raw_received, lost=stats.raw_lost, link_down_at_end=link_down,
    )  # fmt: skip


def _inspect_capture(
    capture: _Capture, options: InspectOptions, link_description: str
) -> InspectSummary:
    """The inspection of a live session's samples (CPU only: a worker thread may run it)."""
    samples, stored, unit, status = capture.samples, capture.stored, capture.unit, capture.status
    site = recording_site(
        "the stream", {"start_time": capture.started.isoformat()}, location=options.location
    )
    t, mag, accel, _ = samples.arrays()
    if options.calibration != "auto":
        calibration = _calibration_file(options.calibration)
    elif stored is not None:
        calibration = _Calibration(
            stored,
            f"the unit's stored calibration (model {stored.model}, field {stored.field_ut:.2f} uT)",
            as_file=_file_of_stored(stored),
        )  # fmt: skip
    else:
        calibration = _fit_of_session(t, mag, accel, _wmm_field(site))
    spans = [(max(float(t[0]), r - STATUS_PERIOD_S), r) for r in capture.flagged_reads]
    summary = _summarise(
        source=f"{unit.name} ({unit.address}) on the {link_description}",
        samples=samples,
        calibration=calibration,
        site=site,
        unit_flags=spans,
        serial=status.serial,
        firmware=status.firmware_text,
        address=unit.address,
        unit_name=unit.name,
    )
    return replace(
        summary,
        received=capture.received,
        lost=capture.lost,
        link_lost_at_end=capture.link_down_at_end,
    )


async def _status_or_none(session: Any) -> Any:
    """A status read that never ends the inspection (a warning when it fails)."""
    from bleak.exc import BleakError

    from compass_studio.device.session import SessionError
    from protocol import ProtocolError

    try:
        return await session.read_status()
    except (BleakError, TimeoutError, OSError, SessionError, ProtocolError) as exc:
        log.warning("status read failed (the unit's own flag is unknown then): %s", exc)
        return None


def _file_of_stored(stored: Any) -> Any:
    from compass_studio.calibration.model import FitModel, as_matrix3, as_vector3
    from compass_studio.files.calfile import CalibrationFile

    return CalibrationFile(
        model=FitModel(stored.model),
        offset_ut=as_vector3(stored.offset_ut),
        soft_iron_inverse=as_matrix3(stored.soft_iron_inverse),
        field_ut=stored.field_ut,
        fit_error_pct=stored.fit_error_pct,
        quality={"verdict": "stored on the unit"},
    )


# --------------------------------------------------------------------------------------------
# the QA report


def interference_section(summary: InspectSummary) -> Any:
    """The QA report's interference section of an inspection."""
    from compass_studio.report import InterferenceSection

    trace = summary.trace
    return InterferenceSection(
        source=summary.source,
        calibration=summary.calibration,
        segments=summary.segments,
        flagged_pct=summary.flagged_pct,
        duration_s=summary.duration_s,
        field_ut_median=summary.field_ut_median,
        dip_deg_median=summary.dip_deg_median,
        baseline_field_ut=summary.baseline_field_ut,
        baseline_dip_deg=summary.baseline_dip_deg,
        field_tolerance_ut=summary.field_tolerance_ut,
        dip_tolerance_deg=summary.dip_tolerance_deg,
        t_s=trace.t_s if trace else np.zeros(0),
        field_ut=trace.field_ut if trace else np.zeros(0),
        dip_deg=trace.dip_deg if trace else np.zeros(0),
    )


def qa_report(summary: InspectSummary, options: InspectOptions) -> Any:
    """The QA report of an inspection: the unit, the site, the calibration used (with its
    samples when it is a fit of the session) and the interference history."""
    from compass_studio.report import (
        CalibrationSection,
        QaReport,
        SiteSection,
        UnitIdentity,
    )

    site = summary.site
    calibration = None
    if summary.calibration_file is not None:
        calibration = CalibrationSection(
            calibration=summary.calibration_file,
            raw_ut=summary.calibration_samples_ut,
            source=summary.calibration,
        )
    return QaReport(
        unit=UnitIdentity(summary.unit_name, summary.serial, summary.firmware, summary.address),
        site=SiteSection.at(site.location, site.date),
        operator=options.operator,
        station=options.station,
        calibration=calibration,
        interference=interference_section(summary),
        note=options.note,
    )


# --------------------------------------------------------------------------------------------
# outputs


def _num(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def segment_dict(seg: HistorySegment) -> dict[str, Any]:
    return {
        "start_s": _num(seg.start_s, 6),
        "end_s": _num(seg.end_s, 6),
        "field_dev_uT_max": _num(seg.field_dev_ut_max),
        "dip_dev_deg_max": _num(seg.dip_dev_deg_max),
        "kind": seg.kind.value,
    }


def summary_json(summary: InspectSummary) -> dict[str, Any]:
    """The --json object: the issue's keys, then what was measured against and where."""
    return {
        "verdict": summary.verdict,
        "segments": [segment_dict(s) for s in summary.segments],
        "flagged_pct": _num(summary.flagged_pct, 3),
        "field_uT_median": _num(summary.field_ut_median),
        "dip_deg_median": _num(summary.dip_deg_median),
        "expected_field_uT": _num(summary.expected_field_ut),
        "expected_dip_deg": _num(summary.expected_dip_deg),
        "baseline_field_uT": _num(summary.baseline_field_ut),
        "baseline_dip_deg": _num(summary.baseline_dip_deg),
        "samples": summary.samples,
        "duration_s": _num(summary.duration_s, 3),
        "calibration": summary.calibration,
    }


def write_segments_csv(path: Path, segments: tuple[HistorySegment, ...]) -> None:
    """One header row, then one row per segment (empty cell: not measured); atomic."""
    with atomic_open(path) as handle:
        handle.write(",".join(SEGMENT_COLUMNS) + "\n")
        for seg in segments:
            row = segment_dict(seg)
            handle.write(",".join("" if row[c] is None else str(row[c]) for c in SEGMENT_COLUMNS))
            handle.write("\n")


def check_options(options: InspectOptions) -> None:
    """Every option of an inspection, before anything runs (BadInput)."""
    if options.input is None and options.link is None:
        raise BadInput("inspect needs --input REC.csv or a unit (--sim, --hci)")
    if options.input is None:
        check_rate(options.rate_hz)
    cal_path = None if options.calibration == "auto" else Path(options.calibration)
    if cal_path is not None:
        _calibration_file(options.calibration)  # a bad file before anything runs
    inputs = [("input", options.input), ("calibration file", cal_path)]
    if options.csv_out is not None:
        check_output(options.csv_out, option="--csv", inputs=inputs)
    if options.report_out is not None:
        check_output(options.report_out, option="--report", inputs=inputs)
        check_report_path(options.report_out, [options.input, cal_path, options.csv_out])


async def run_inspect(options: InspectOptions) -> InspectSummary:
    """Inspect (see the module docstring for the outcomes)."""
    check_options(options)
    if options.input is not None:
        summary = _inspect_recording(options, options.input)
    else:
        assert options.link is not None
        summary = await run_ble(_inspect_live(options, options.link), options.link)
    summary = write_outputs(summary, options)
    if summary.link_lost_at_end:
        raise InspectionIncomplete(summary)
    return summary


def write_outputs(summary: InspectSummary, options: InspectOptions) -> InspectSummary:
    """The segments' CSV and the QA report an inspection asked for (`JobFailed` when one
    cannot be written); the summary names them."""
    if options.csv_out is not None:
        try:
            write_segments_csv(options.csv_out, summary.segments)
        except OSError as exc:
            raise write_failed(options.csv_out, exc) from None
        summary = replace(summary, csv_out=options.csv_out)
    if options.report_out is not None:
        from compass_studio.report import write_qa_report

        try:
            write_qa_report(qa_report(summary, options), options.report_out)
        except OSError as exc:
            raise write_failed(options.report_out, exc) from None
        summary = replace(summary, report=options.report_out)
    return summary
