"""The `stream --all` job: every unit of a tray streams at once, each into its own file.

Owns `StreamAllOptions`, `UnitStream`, `StreamAllSummary`, `run_stream_all`, `unit_json()`
and `batch_json()`. One link (one adapter or virtual controller) and one `StreamSession` (one
bleak client) per unit, on the CLI's one asyncio loop: the units are found by one scan
(`tray.find_tray`), connected one after another, and each runs the single-unit stream
(`stream.stream_on_link`: rings drained a few times a second, status reads, gaps, the file
written as it streams) into `DIRECTORY/stream-SSSSSSSS.csv` (its serial in 8 hex digits).
`on_unit` is called on the loop as each unit finishes.

A unit that cannot be reached, receives nothing, or whose link is down at the end is one
result with an `error` (its file, if anything arrived, is kept); the others go on. Outcomes:
the summary when every unit was reported; `tray.NoUnitFinished` (exit 1) when none finished;
`JobFailed` when the link itself failed or no unit was found; `BadInput` for bad input. A
`StopRequest` (SIGINT, SIGTERM, SIGHUP) ends every stream early, each file finalised.
"""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from bleak.exc import BleakError

from compass_studio.device.link import FoundUnit, Link, LinkError, LinkSpec, open_link
from compass_studio.device.session import SessionError
from compass_studio.jobs.common import run_ble, write_failed
from compass_studio.jobs.errors import BadInput, JobFailed
from compass_studio.jobs.stream import (
    NothingReceived,
    StopRequest,
    StreamOptions,
    StreamSummary,
    stream_on_link,
)
from compass_studio.jobs.tray import NoUnitFinished, find_tray, unit_file_name
from protocol.errors import ProtocolError

__all__ = [
    "NoUnitFinished",
    "StreamAllOptions",
    "StreamAllSummary",
    "UnitStream",
    "batch_json",
    "run_stream_all",
    "stream_file_name",
    "unit_json",
]

_UNIT_FAILURES = (SessionError, LinkError, BleakError, TimeoutError, ProtocolError, JobFailed)


def stream_file_name(serial: int) -> str:
    """A unit's file in the `--out` directory: `stream-00000A11.csv`."""
    return unit_file_name("stream", serial, ".csv")


@dataclass(frozen=True)
class StreamAllOptions:
    """`stream` is one unit's options with `out` the directory (its `address` unused)."""

    link: LinkSpec
    stream: StreamOptions
    expected_units: int | None = None  # the emulator's `--units K`; None: one scan's worth


@dataclass(frozen=True)
class UnitStream:
    address: str
    name: str
    summary: StreamSummary | None = None  # also with `error` when the link was lost at the end
    error: str | None = None


@dataclass(frozen=True)
class StreamAllSummary:
    units: tuple[UnitStream, ...]

    @property
    def failed(self) -> int:
        return sum(1 for u in self.units if u.error is not None)

    @property
    def stopped_by(self) -> str | None:
        return next((u.summary.stopped_by for u in self.units if u.summary), None)


def _number(value: float) -> float | None:
    return round(float(value), 6) if math.isfinite(value) else None


def unit_json(result: UnitStream) -> dict[str, Any]:
    """A unit's `--json` line: address, serial, file, the single-unit stream keys."""
    s = result.summary
    line: dict[str, Any] = {
        "address": result.address,
        "serial": None if s is None else s.serial,
        "out": None if s is None or s.out is None or not s.rows_written else str(s.out),
    }
    if s is not None:
        line.update(
            {
                "received": s.received,
                "lost": s.lost,
                "rate_hz": _number(s.rate_hz),
                "latency_ms_p50": _number(s.latency_ms_p50),
                "latency_ms_p99": _number(s.latency_ms_p99),
                "reconnects": s.reconnects,
                "gaps": [
                    {"start_s": _number(g.start_s), "end_s": _number(g.end_s), "lost": g.lost}
                    for g in s.gaps
                ],
            }
        )
    else:
        line.update({"received": 0, "lost": 0})
    if result.error is not None:
        line["error"] = result.error
    return line


def batch_json(summary: StreamAllSummary) -> dict[str, Any]:
    """The last `--json` line: units, received and lost in all, the units that failed."""
    done = [u.summary for u in summary.units if u.summary is not None]
    return {
        "units": len(summary.units),
        "received": sum(s.received for s in done),
        "lost": sum(s.lost for s in done),
        "failed": summary.failed,
    }


def _check(options: StreamAllOptions) -> None:
    directory = options.stream.out
    if not directory.is_dir():
        raise BadInput(f"--out {directory}: with --all, --out names an existing directory")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise BadInput(f"--out {directory}: directory is not writable")


async def run_stream_all(
    options: StreamAllOptions,
    stop: StopRequest | None = None,
    on_unit: Callable[[UnitStream], None] | None = None,
) -> StreamAllSummary:
    """Stream every unit of the tray (see the module docstring for the outcomes)."""
    _check(options)
    stop = stop or StopRequest()
    results = await run_ble(_run(options, stop, on_unit), options.link)
    summary = StreamAllSummary(tuple(results))
    if summary.failed == len(summary.units) and summary.stopped_by is None:
        raise NoUnitFinished(summary, "streamed")
    return summary


async def _run(
    options: StreamAllOptions, stop: StopRequest, on_unit: Callable[[UnitStream], None] | None
) -> list[UnitStream]:
    async with open_link(options.link) as link:
        tray = await find_tray(
            link, expected=options.expected_units, timeout_s=options.stream.timeout_s
        )
        connect_lock = asyncio.Lock()

        async def one(found: FoundUnit) -> UnitStream:
            result = await _stream_unit(link, found, options, stop, connect_lock)
            if on_unit is not None:
                on_unit(result)
            return result

        return list(await asyncio.gather(*(one(found) for found in tray)))


async def _stream_unit(
    link: Link,
    found: FoundUnit,
    options: StreamAllOptions,
    stop: StopRequest,
    connect_lock: asyncio.Lock,
) -> UnitStream:
    directory = options.stream.out
    unit_options = replace(options.stream, address=found.address)
    result = UnitStream(address=found.address, name=found.name)
    try:
        summary = await stream_on_link(
            link,
            unit_options,
            stop,
            out_for_serial=lambda serial: directory / stream_file_name(serial),
            connect_lock=connect_lock,
        )
    except NothingReceived:
        return replace(result, error=f"no sample arrived in {options.stream.duration_s:g} s")
    except OSError as exc:
        return replace(result, error=str(write_failed(directory, exc)))
    except _UNIT_FAILURES as exc:
        return replace(result, error=str(exc) or type(exc).__name__)
    except asyncio.CancelledError:
        task = asyncio.current_task()
        if task is not None and task.cancelling():
            raise  # the job itself is being stopped
        return replace(result, error="the link went away in the middle of a GATT call")
    if summary.link_lost_at_end and summary.stopped_by is None:
        return replace(
            result,
            summary=summary,
            error=f"the link was lost at t_s={summary.last_t_s:.3f} and did not come back; "
            f"{summary.rows_written} rows kept in {summary.out}",
        )
    return replace(result, summary=summary)
