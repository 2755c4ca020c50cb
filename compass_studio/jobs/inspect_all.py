"""The `inspect --all` job: every unit of a tray inspected at once, each into its own files.

Owns `InspectAllOptions`, `UnitInspection`, `InspectAllSummary`, `run_inspect_all`,
`inspect_file_name()`, `unit_json()` and `batch_json()`. One link (one adapter or virtual
controller) and one `StreamSession` (one bleak client) per unit, on the CLI's one asyncio loop:
the units are found by one scan (`tray.find_tray`), connected one after another, and each runs
the single-unit live inspection (`inspect.inspect_on_link`: a raw stream with the gyroscope on,
status reads once a second, the analysis on a worker thread). Each unit uses its own
calibration (`auto`: the one stored on it, else a fit of its session). With a directory for
`csv_dir` / `report_dir`, a unit's segments go to `inspect-SSSSSSSS.csv` and its QA report to
`inspect-SSSSSSSS.pdf` (and its CSV beside it), named by its serial in 8 hex digits; a
directory that does not exist yet is created (and removed again if the job fails with it
empty). `on_unit` is called on the loop as each unit finishes.

A unit that cannot be reached, receives nothing, or whose link is down when its time is over
is one result with an `error` (the others go on). Outcomes: the summary when every unit was
reported; `tray.NoUnitFinished` (exit 1) when none finished; `OutputsNotWritten` (exit 1) when a
unit's file could not be written (every result is still reported); `JobFailed` when the link
itself failed or no unit was found; `BadInput` for bad input.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bleak.exc import BleakError

from compass_studio.device.link import FoundUnit, Link, LinkError, LinkSpec, open_link
from compass_studio.device.session import SessionError
from compass_studio.jobs.common import run_ble
from compass_studio.jobs.errors import BadInput, JobError, JobFailed
from compass_studio.jobs.inspect import (
    InspectOptions,
    InspectSummary,
    LinkLostAtEnd,
    check_options,
    inspect_on_link,
    summary_json,
    write_outputs,
)
from compass_studio.jobs.tray import (
    NoUnitFinished,
    check_label,
    find_tray,
    new_batch_id,
    unit_file_name,
)
from protocol.errors import ProtocolError

__all__ = [
    "InspectAllOptions",
    "InspectAllSummary",
    "NoUnitFinished",
    "OutputsNotWritten",
    "UnitInspection",
    "batch_json",
    "inspect_file_name",
    "run_inspect_all",
    "unit_json",
]

log = logging.getLogger(__name__)

_VERDICTS = ("flagged", "clean")
#: what ends one unit's run (its line gets `error`); the others go on
_UNIT_FAILURES = (
    SessionError,
    LinkError,
    BleakError,
    TimeoutError,
    OSError,
    ProtocolError,
    JobError,
)


def inspect_file_name(serial: int, suffix: str) -> str:
    """A unit's file in the `--csv` or `--report` directory: `inspect-00000A11.csv`."""
    return unit_file_name("inspect", serial, suffix)


@dataclass(frozen=True)
class InspectAllOptions:
    """`inspect` is one unit's options (its `address`, `input`, `csv_out` and `report_out`
    unused); `csv_dir` and `report_dir` are directories."""

    link: LinkSpec
    inspect: InspectOptions
    expected_units: int | None = None  # the emulator's `--units K`; None: one scan's worth
    csv_dir: Path | None = None
    report_dir: Path | None = None
    batch: str | None = None  # None: `tray.new_batch_id()`


@dataclass(frozen=True)
class UnitInspection:
    """One unit's outcome: `summary` when it finished, else `error` (why it dropped out)."""

    address: str
    name: str
    serial: int | None = None
    summary: InspectSummary | None = None
    received: int = 0  # raw samples
    lost: int = 0
    error: str | None = None
    output_error: str | None = None  # finished, but its file could not be written


@dataclass(frozen=True)
class InspectAllSummary:
    batch: str
    units: tuple[UnitInspection, ...]

    def count(self, verdict: str) -> int:
        return sum(1 for u in self.units if u.summary and u.summary.verdict == verdict)

    @property
    def failed(self) -> int:
        return sum(1 for u in self.units if u.error is not None)


class OutputsNotWritten(JobFailed):
    """Every unit was reported, but some units' files could not be written."""

    def __init__(self, summary: InspectAllSummary) -> None:
        missing = [u for u in summary.units if u.output_error]
        super().__init__(f"{len(missing)} unit(s) without their files: {missing[0].output_error}")
        self.summary = summary


def unit_json(result: UnitInspection) -> dict[str, Any]:
    """A unit's `--json` line: address, serial, the single-unit keys, its files, received,
    lost (an `error` instead of the single-unit keys when it dropped out)."""
    line: dict[str, Any] = {"address": result.address, "serial": result.serial}
    s = result.summary
    if s is not None:
        line.update(summary_json(s))
        line["csv"] = None if s.csv_out is None else str(s.csv_out)
        line["report"] = None if s.report is None else str(s.report)
    else:
        line["error"] = result.error
    line["received"] = result.received
    line["lost"] = result.lost
    if result.output_error is not None:
        line["output_error"] = result.output_error
    return line


def batch_json(summary: InspectAllSummary) -> dict[str, Any]:
    """The last `--json` line: the batch, its units, how many flagged, clean, failed."""
    line: dict[str, Any] = {"batch": summary.batch, "units": len(summary.units)}
    line.update({verdict: summary.count(verdict) for verdict in _VERDICTS})
    line["failed"] = summary.failed
    return line


# --------------------------------------------------------------------------------------------
# options


def _check(options: InspectAllOptions) -> InspectAllOptions:
    one = options.inspect
    if one.input is not None or one.address is not None:
        raise BadInput("--all inspects every live unit: not --input or --address")
    if one.calibration != "auto":
        raise BadInput(
            f"--all uses each unit's own calibration: not --calibration {one.calibration}"
        )
    check_options(replace(one, link=options.link, csv_out=None, report_out=None))
    dirs = [("--csv", options.csv_dir), ("--report", options.report_dir)]
    for option, path in dirs:
        if path is not None and path.exists() and not path.is_dir():
            raise BadInput(f"{option} {path}: with --all, {option} names a directory, not a file")
    csv_dir, report_dir = options.csv_dir, options.report_dir
    if csv_dir is not None and report_dir is not None and csv_dir.resolve() == report_dir.resolve():
        raise BadInput(
            f"--csv and --report name one directory {csv_dir}: a unit's report CSV "
            "(inspect-SSSSSSSS.csv beside its PDF) would overwrite its segments"
        )
    return replace(
        options,
        inspect=replace(
            one,
            link=options.link,
            station=check_label("--station", one.station),
            operator=check_label("--operator", one.operator),
        ),
        batch=check_label("--batch", options.batch) or new_batch_id(),
    )


@contextlib.contextmanager
def _output_dirs(options: InspectAllOptions) -> Iterator[None]:
    """The output directories, created if missing (BadInput if that fails or one is not
    writable); the ones created are removed again when the job fails with them empty."""
    created: list[Path] = []
    try:
        for option, path in (("--csv", options.csv_dir), ("--report", options.report_dir)):
            if path is None:
                continue
            if not path.is_dir():
                try:
                    path.mkdir()
                except OSError as exc:
                    raise BadInput(f"{option} {path}: cannot create the directory: "
                                   f"{exc.strerror or exc}") from None  # fmt: skip
                created.append(path)
            if not os.access(path, os.W_OK | os.X_OK):
                raise BadInput(f"{option} {path}: directory is not writable")
        yield
    except BaseException:
        for path in reversed(created):
            with contextlib.suppress(OSError):
                path.rmdir()  # only when empty
        raise


# --------------------------------------------------------------------------------------------
# the run


async def run_inspect_all(
    options: InspectAllOptions, on_unit: Callable[[UnitInspection], None] | None = None
) -> InspectAllSummary:
    """Inspect every unit of the tray (see the module docstring for the outcomes)."""
    options = _check(options)
    assert options.batch is not None
    with _output_dirs(options):
        results = await run_ble(_run(options, on_unit), options.link)
        summary = InspectAllSummary(batch=options.batch, units=tuple(results))
        if summary.failed == len(summary.units):
            raise NoUnitFinished(summary)
    if any(u.output_error for u in summary.units):
        raise OutputsNotWritten(summary)
    return summary


async def _run(
    options: InspectAllOptions, on_unit: Callable[[UnitInspection], None] | None
) -> list[UnitInspection]:
    async with open_link(options.link) as link:
        tray = await find_tray(
            link, expected=options.expected_units, timeout_s=options.inspect.timeout_s
        )
        log.info("%d units: %s", len(tray), ", ".join(u.name for u in tray))
        connect_lock = asyncio.Lock()

        async def one(found: FoundUnit) -> UnitInspection:
            result = await _inspect_unit(link, found, options, connect_lock)
            result = await _write(result, options)
            if on_unit is not None:
                on_unit(result)
            return result

        return list(await asyncio.gather(*(one(found) for found in tray)))


async def _inspect_unit(
    link: Link, found: FoundUnit, options: InspectAllOptions, connect_lock: asyncio.Lock
) -> UnitInspection:
    serials: list[int] = []
    result = UnitInspection(address=found.address, name=found.name)
    try:
        summary = await inspect_on_link(
            link,
            replace(options.inspect, address=found.address),
            connect_lock=connect_lock,
            require_link_at_end=True,
            on_serial=serials.append,
        )
    except LinkLostAtEnd as exc:
        return replace(
            result, serial=_first(serials), received=exc.received, lost=exc.lost, error=str(exc)
        )
    except _UNIT_FAILURES as exc:
        log.info("%s dropped out", found.name, exc_info=True)
        return replace(result, serial=_first(serials), error=str(exc) or type(exc).__name__)
    except asyncio.CancelledError:
        task = asyncio.current_task()
        if task is not None and task.cancelling():
            raise  # the job itself is being stopped
        # a GATT call the dropped link cancelled under us: this unit only
        return replace(
            result,
            serial=_first(serials),
            error="the link went away in the middle of a GATT call",
        )
    return replace(
        result,
        serial=summary.serial,
        summary=summary,
        received=summary.received or 0,
        lost=summary.lost or 0,
    )


def _first(serials: list[int]) -> int | None:
    return serials[0] if serials else None


async def _write(result: UnitInspection, options: InspectAllOptions) -> UnitInspection:
    """A finished unit's files, named by its serial (on a worker thread: the others stream)."""
    if result.summary is None or result.serial is None:
        return result
    if options.csv_dir is None and options.report_dir is None:
        return result
    unit_options = replace(
        options.inspect,
        csv_out=_in(options.csv_dir, result.serial, ".csv"),
        report_out=_in(options.report_dir, result.serial, ".pdf"),
    )
    loop = asyncio.get_running_loop()
    try:
        summary = await loop.run_in_executor(None, write_outputs, result.summary, unit_options)
    except JobFailed as exc:
        return replace(result, output_error=str(exc))
    return replace(result, summary=summary)


def _in(directory: Path | None, serial: int, suffix: str) -> Path | None:
    return None if directory is None else directory / inspect_file_name(serial, suffix)
