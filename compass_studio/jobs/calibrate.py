"""The `calibrate` job: the calibration engine on a live raw stream or on a recording.

Owns the CLI flow of issue 6: collect raw samples (a `StreamSession` with the raw stream on, or
a raw recording), feed them to the engine's `LiveCalibrator` in stream-time order, take the
final report, print every quality figure with the verdict, reasons and hints (or one JSON
object), optionally write the calibration to the unit (write, read back, compare, commit:
`calibration.writeback`), export it (`calibration.calfile`) and store the record
(`calibration.records`). The live part runs on the CLI's one asyncio loop; refits run on the
calibrator's worker thread.

Exit status: 0 when the job ran (whatever the verdict) and, with `--write`, the calibration was
written and confirmed; 1 when `--write` was asked but nothing was written (verdict not good or
acceptable, or a write-back step failed) or the unit could not be reached; 2 for bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from compass_studio.calibration import ExpectedField, QualityReport, expected_field
from compass_studio.calibration.live import LiveCalibrator
from protocol.scales import (
    ACCEL_MPS2_PER_COUNT,
    MAG_SATURATION_UT,
    MAG_UT_PER_COUNT,
)

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

FEED_CHUNK_S = 0.25
DEFAULT_SIM_SCENARIO = "figure-eight"


class CalibrateUsageError(Exception):
    """Bad input for calibrate (exit 2)."""


class CalibrateFailed(Exception):
    """The job could not do what was asked (exit 1)."""


@dataclass
class CalibrateOutcome:
    report: QualityReport
    source: str
    serial: int | None = None
    firmware: str | None = None
    written: bool = False
    write_steps: list[tuple[str, bool, str]] = field(default_factory=list)
    record_id: int | None = None
    exported: str | None = None
    samples: int = 0


def _feed_chunks(
    calibrator: LiveCalibrator, t_s: FloatArray, mag_ut: FloatArray, accel_mps2: FloatArray
) -> None:
    """Feed in chunks of FEED_CHUNK_S stream time, waiting for each refit (as live would)."""
    if t_s.size == 0:
        return
    edges = np.searchsorted(t_s, np.arange(t_s[0], t_s[-1] + FEED_CHUNK_S, FEED_CHUNK_S))
    edges = np.unique(np.append(edges, t_s.size))
    start = 0
    for end in edges:
        if end <= start:
            continue
        calibrator.feed(mag_ut[start:end], accel_mps2[start:end], t_s[start:end])
        calibrator.wait()
        start = int(end)


def _final_report(calibrator: LiveCalibrator) -> QualityReport:
    calibrator.wait()
    calibrator.refit_now()
    snap = calibrator.wait()
    if snap is None:
        raise CalibrateFailed("the calibration engine produced no result")
    return snap.report


def calibrate_recording(path: Any, expected: ExpectedField | None) -> CalibrateOutcome:
    from compass_studio.recording import RecordingError, read_raw_recording

    try:
        rec = read_raw_recording(path)
    except RecordingError as exc:
        raise CalibrateUsageError(str(exc)) from None
    with LiveCalibrator(expected=expected, saturation_ut=MAG_SATURATION_UT) as calibrator:
        _feed_chunks(calibrator, rec.t_s, rec.mag_ut, rec.accel_mps2)
        report = _final_report(calibrator)
    serial = None
    text = rec.metadata.get("serial")
    if text:
        try:
            serial = int(text, 0)
        except ValueError:
            serial = None
    return CalibrateOutcome(
        report=report,
        source=str(path),
        serial=serial,
        firmware=rec.metadata.get("firmware"),
        samples=len(rec),
    )


async def calibrate_live(args: argparse.Namespace, expected: ExpectedField | None) -> Any:
    from compass_studio.calibration.writeback import write_calibration
    from compass_studio.link import LinkSpec, open_link
    from compass_studio.session import RAW_FIELDS, SessionState, StreamConfig, StreamSession

    spec = LinkSpec(
        sim=bool(args.sim),
        hci=args.hci,
        scenario=args.scenario or (DEFAULT_SIM_SCENARIO if args.sim else None),
        seed=args.seed,
        link_interval_ms=args.link_interval_ms,
    )
    rate = args.rate
    run_col, counter_col = RAW_FIELDS.index("run"), RAW_FIELDS.index("counter")
    mag_cols = slice(RAW_FIELDS.index("mx"), RAW_FIELDS.index("mz") + 1)
    accel_cols = slice(RAW_FIELDS.index("ax"), RAW_FIELDS.index("az") + 1)
    calibrator = LiveCalibrator(expected=expected, saturation_ut=MAG_SATURATION_UT)
    try:
        async with open_link(spec) as link:
            session = StreamSession(link, capacity_s=max(30.0, 2 * FEED_CHUNK_S + 10))
            try:
                unit = await session.connect(args.address, timeout_s=args.timeout)
                status = await session.read_status()
                await session.start(StreamConfig(rate_hz=rate, raw=True))
                loop = asyncio.get_running_loop()
                t_end = loop.time() + args.duration
                cursor = 0
                n_samples = 0

                def drain() -> int:
                    nonlocal cursor
                    rows, missed = session.raw.since(cursor)
                    cursor = session.raw.total
                    if missed:
                        log.warning(
                            "%d raw samples overwritten before the calibrator saw them", missed
                        )
                    if rows.shape[0]:
                        # a later run (after a reconnect) is placed far later in stream time
                        t_s = rows[:, counter_col] / rate + 1e6 * (rows[:, run_col] - 1)
                        calibrator.feed(
                            rows[:, mag_cols] * MAG_UT_PER_COUNT,
                            rows[:, accel_cols] * ACCEL_MPS2_PER_COUNT,
                            t_s,
                        )
                    return int(rows.shape[0])

                while loop.time() < t_end:
                    await asyncio.sleep(FEED_CHUNK_S)
                    n_samples += drain()
                if session.state is SessionState.STREAMING:
                    await session.stop()
                await asyncio.sleep(0.05)
                n_samples += drain()
                report = await asyncio.get_running_loop().run_in_executor(
                    None, _final_report, calibrator
                )
                outcome = CalibrateOutcome(
                    report=report,
                    source=f"{unit.name} ({unit.address}) on the {spec.description}",
                    serial=status.serial,
                    firmware=".".join(str(v) for v in status.firmware_version),
                    samples=n_samples,
                )
                if args.write and report.accepted and report.fit is not None:
                    wb = await write_calibration(session.client, report.fit.to_protocol)
                    outcome.write_steps = [(s.name, s.ok, s.message) for s in wb.steps]
                    outcome.written = wb.ok
                return outcome
            finally:
                await session.close()
    finally:
        calibrator.close()


def _location_dict(args: argparse.Namespace) -> dict[str, float] | None:
    if args.location is None:
        return None
    lat, lon = args.location
    return {"lat_deg": lat, "lon_deg": lon, "alt_km": 0.1, "year": 2026.95}


def _num(value: float | None, digits: int = 6) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def result_json(outcome: CalibrateOutcome) -> dict[str, Any]:
    """The --json object: exactly the keys of issue 6."""
    report = outcome.report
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
        "written": outcome.written,
    }


def _print_human(outcome: CalibrateOutcome, args: argparse.Namespace) -> None:
    report = outcome.report
    f = report.figures
    fit = report.fit

    def fmt(value: float | None, spec: str = ".2f") -> str:
        return "n/a" if value is None or not math.isfinite(value) else format(value, spec)

    lines = [
        f"source          {outcome.source} ({outcome.samples} samples, {f.sample_count} kept)",
        f"verdict         {report.verdict.value.upper()}",
        f"model           {int(fit.model) if fit else '-'} parameters (Bc = W^-1 (Br - V))",
        f"fit error       {fmt(f.fit_error_pct)} %",
        f"RMS residual    {fmt(f.rms_residual_ut, '.3f')} uT",
        f"gaps            {fmt(f.gaps_pct, '.1f')} %",
        f"variance        {fmt(f.variance_pct)} %",
        f"wobble          {fmt(f.wobble_pct)} %",
        f"field           {fmt(f.field_ut)} uT"
        + (f" (expected {fmt(f.expected_field_ut)} uT)" if f.expected_field_ut else ""),
        f"dip             {fmt(f.dip_deg, '.1f')} deg"
        + (
            f" (expected {fmt(f.expected_inclination_deg, '.1f')} deg)"
            if f.expected_inclination_deg
            else ""
        ),
        f"saturated       {fmt(100 * f.saturated_fraction, '.1f')} % of samples"
        + (f" (axes {', '.join(f.saturated_axes)})" if f.saturated_axes else ""),
    ]
    if fit is not None:
        v = fit.offset_ut
        lines.append(f"hard iron V     {v[0]:.3f} {v[1]:.3f} {v[2]:.3f} uT")
        for i, row in enumerate(fit.soft_iron_inverse):
            label = "soft iron W^-1 " if i == 0 else "               "
            lines.append(f"{label} {row[0]:.6f} {row[1]:.6f} {row[2]:.6f}")
    for reason in report.reasons:
        lines.append(f"reason          {reason.message}")
        if reason.hint:
            lines.append(f"  hint          {reason.hint}")
    for name, ok, message in outcome.write_steps:
        lines.append(f"write-back      {name}: {'ok' if ok else 'FAILED'}: {message}")
    if args.write:
        lines.append(f"written         {'yes' if outcome.written else 'no'}")
    if outcome.exported:
        lines.append(f"exported        {outcome.exported}")
    if outcome.record_id is not None:
        lines.append(f"record          #{outcome.record_id}")
    sys.stdout.write("\n".join(lines) + "\n")


def run_calibrate(args: argparse.Namespace) -> int:
    """The calibrate command (see module docstring for exit statuses)."""
    from compass_studio.calibration import calfile, records

    if args.input is not None and args.write:
        raise CalibrateUsageError(
            "--write needs a unit (--sim, --hci or the OS stack), not --input"
        )
    if args.input is not None and (args.scenario or args.link_interval_ms):
        raise CalibrateUsageError("--scenario and --link-interval-ms need --sim")
    if args.out is not None and str(args.out.parent) and not args.out.parent.is_dir():
        raise CalibrateUsageError(f"{args.out}: directory {args.out.parent} does not exist")
    expected = expected_field(*args.location) if args.location else None

    if args.input is not None:
        outcome = calibrate_recording(args.input, expected)
    else:
        from compass_studio.cli import _run_job

        outcome = asyncio.run(_run_job(calibrate_live(args, expected)))

    location = _location_dict(args)
    if args.out is not None:
        if outcome.report.fit is None:
            log.warning("no fit to export to %s", args.out)
        else:
            cal = calfile.CalibrationFile.from_report(
                outcome.report,
                serial=outcome.serial,
                firmware=outcome.firmware,
                location=location,
            )
            calfile.save(cal, args.out)
            outcome.exported = str(args.out)
    try:
        with records.RecordStore(args.records) as store:
            loc = (
                (location["lat_deg"], location["lon_deg"], location["alt_km"]) if location else None
            )
            record = records.record_from_report(
                outcome.report,
                serial=outcome.serial,
                firmware=outcome.firmware,
                written=outcome.written,
                location=loc,
            )
            outcome.record_id = store.add(record)
    except Exception as exc:  # the result is still printed; the record store is reported
        log.error("could not store the calibration record: %s", exc)

    if args.json:
        sys.stdout.write(json.dumps(result_json(outcome), allow_nan=False) + "\n")
    else:
        _print_human(outcome, args)
    if args.write and not outcome.written:
        why = (
            f"verdict {outcome.report.verdict.value}: not written"
            if not outcome.report.accepted
            else "write-back failed: " + "; ".join(m for _, ok, m in outcome.write_steps if not ok)
        )
        raise CalibrateFailed(why)
    return 0
