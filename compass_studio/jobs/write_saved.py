"""The `calibrate --from CAL.json --write` job: a saved calibration file written to a unit.

Owns `WriteSavedOptions`, `WriteSavedSummary`, `WriteNotConfirmed` and `run_write_saved`: load
and check the file (`files.calfile`, as a unit would take it: a bad file is `BadInput` before
anything connects), connect, read the unit's status, refuse a file made for another unit
(its `unit.serial` differs from the unit's), then the usual write-back (`device.writeback`:
write, read back, compare, commit, status) with every step kept. Once the write-back ran, the
attempt is stored as a calibration record (`files.records.record_from_file`: the file's
figures, the unit, confirmed or not), so the records say what each unit runs.
`summary_json()` is the `--json` object: the keys of `calibrate --json` (the figures the file
carries, null where it carries none) with `written`.

Outcomes: the summary when the unit confirmed the calibration (read back equal, committed,
stored in NVM) and the record was stored; `WriteNotConfirmed` (exit 1, carrying the summary)
when the unit did not confirm it or the record could not be stored; `JobFailed` when no unit
could be reached; `BadInput` for a bad file. Runs on the CLI's one asyncio loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from compass_studio.device.link import LinkSpec
from compass_studio.files import calfile
from compass_studio.jobs.common import run_ble
from compass_studio.jobs.errors import BadInput, JobFailed

if TYPE_CHECKING:
    from compass_studio.files.records import RecordStore

__all__ = [
    "WriteNotConfirmed",
    "WriteSavedOptions",
    "WriteSavedSummary",
    "load_saved",
    "run_write_saved",
    "summary_json",
]


@dataclass(frozen=True)
class WriteSavedOptions:
    link: LinkSpec
    path: Path
    address: str | None = None
    timeout_s: float = 10.0
    records_url: str | None = None  # None: the default store (files.records.default_url)


@dataclass(frozen=True)
class WriteSavedSummary:
    calibration: calfile.CalibrationFile
    source: str
    serial: int | None = None  # the unit's
    firmware: str | None = None
    written: bool = False
    write_steps: tuple[tuple[str, bool, str], ...] = ()
    #: why nothing was written before the write-back began (e.g. another unit's file)
    refused: str | None = None
    record_id: int | None = None  # the stored record of the attempt
    record_error: str | None = None  # why it could not be stored


class WriteNotConfirmed(JobFailed):
    """The unit did not confirm the calibration; `summary` says which step failed."""

    def __init__(self, summary: WriteSavedSummary) -> None:
        failed = [m for name, ok, m in summary.write_steps if not ok]
        why = summary.refused or "; ".join(failed) or "no step ran"
        if summary.written:  # confirmed by the unit, but not on record
            message = f"{summary.source}: written, but {summary.record_error}"
        else:
            message = f"{summary.source}: not written: {why}"
            if summary.record_error is not None:
                message += f"; {summary.record_error}"
        super().__init__(message)
        self.summary = summary


def load_saved(path: Path) -> calfile.CalibrationFile:
    """The calibration file, checked as a unit would take it (BadInput naming the problem)."""
    if not path.exists():
        raise BadInput(f"{path}: file not found")
    if path.is_dir():
        raise BadInput(f"{path}: is a directory, not a calibration file")
    try:
        return calfile.load(path)
    except (calfile.CalFileError, OSError) as exc:
        message = str(exc)
        raise BadInput(message if str(path) in message else f"{path}: {message}") from None


async def _write(options: WriteSavedOptions, cal: calfile.CalibrationFile) -> WriteSavedSummary:
    from compass_studio.device.link import open_link
    from compass_studio.device.session import StreamSession
    from compass_studio.device.writeback import write_calibration

    async with open_link(options.link) as link:
        session = StreamSession(link, capacity_s=5.0)
        try:
            unit = await session.connect(options.address, timeout_s=options.timeout_s)
            status = await session.read_status()
            summary = WriteSavedSummary(
                calibration=cal,
                source=str(options.path),
                serial=status.serial,
                firmware=status.firmware_text,
            )
            if cal.serial is not None and cal.serial != status.serial:
                return replace(
                    summary,
                    refused=f"the file is the calibration of unit 0x{cal.serial:08X}, "
                    f"{unit.name} is unit 0x{status.serial:08X}",
                )
            report = await write_calibration(
                session.client, cal.to_protocol, timeout_s=options.timeout_s
            )
            return replace(
                summary,
                written=report.ok,
                write_steps=tuple((s.name, s.ok, s.message) for s in report.steps),
            )
        finally:
            await session.close()


def _store(store: RecordStore, summary: WriteSavedSummary) -> WriteSavedSummary:
    from compass_studio.files.records import RecordStoreError, record_from_file

    record = record_from_file(
        summary.calibration,
        serial=summary.serial,
        firmware=summary.firmware,
        written=summary.written,
        source=f"{summary.source} (a saved calibration file)",
    )
    try:
        return replace(summary, record_id=store.add(record))
    except RecordStoreError as exc:
        return replace(summary, record_error=f"the calibration record was not stored: {exc}")


async def run_write_saved(options: WriteSavedOptions) -> WriteSavedSummary:
    """Write the saved calibration (see the module docstring for the outcomes)."""
    from compass_studio.jobs.records import open_store

    cal = load_saved(options.path)
    # the store first: a unit is not changed when its change could not be recorded
    store = open_store(options.records_url)
    try:
        summary = await run_ble(_write(options, cal), options.link)
        if summary.write_steps:  # the write-back ran: the unit may have changed
            summary = _store(store, summary)
    finally:
        store.close()
    if not summary.written or summary.record_error is not None:
        raise WriteNotConfirmed(summary)
    return summary


def _num(value: object, digits: int = 6) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return round(float(value), digits)


def summary_json(summary: WriteSavedSummary) -> dict[str, Any]:
    """The keys of `calibrate --json`, from the file (null where it carries no figure)."""
    cal = summary.calibration
    q = cal.quality
    verdict = q.get("verdict")
    return {
        "verdict": verdict if isinstance(verdict, str) else None,
        "model": int(cal.model),
        "fit_error_pct": _num(cal.fit_error_pct),
        "rms_uT": _num(q.get("rms_residual_ut")),
        "gaps_pct": _num(q.get("gaps_pct")),
        "variance_pct": _num(q.get("variance_pct")),
        "wobble_pct": _num(q.get("wobble_pct")),
        "field_uT": _num(cal.field_ut),
        "hard_iron_uT": [_num(v) for v in cal.offset_ut],
        "soft_iron": [[_num(v, 8) for v in row] for row in cal.soft_iron_inverse],
        "written": summary.written,
        "predicted_heading_error_deg": _num(q.get("predicted_heading_error_deg")),
        "predicted_heading_rms_deg": _num(q.get("predicted_heading_rms_deg")),
    }
