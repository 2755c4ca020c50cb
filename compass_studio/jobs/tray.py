"""What the `--all` jobs share: the tray of units one adapter sees, and a batch's identity.

Owns `find_tray()` (every unit advertising the compass service on one link, by address),
`TRAY_SCAN_S` (how long a scan looks when the number of units is not known), `unit_file_name()`
(a unit's file in an output directory, named by its serial), `new_batch_id()` and
`check_label()` (station, operator and batch names: printable, at most `LABEL_MAX_CHARS`), and
`NoUnitFinished` (the failure of a tray job none of whose units finished).
Connections are made one at a time (`CONNECT_LOCK` of each job: a controller creates one
connection at a time), streams then run together on the CLI's one asyncio loop, one bleak
client per unit.
"""

from __future__ import annotations

import asyncio
import datetime as dt
from typing import Any

from compass_studio.device.link import FoundUnit, Link, LinkError
from compass_studio.jobs.errors import BadInput, JobFailed

__all__ = [
    "LABEL_MAX_CHARS",
    "TRAY_SCAN_S",
    "NoUnitFinished",
    "check_label",
    "find_tray",
    "new_batch_id",
    "unit_file_name",
]


class NoUnitFinished(JobFailed):
    """Units were found but none finished; `summary` (the job's, with its `units`) lists them
    with their errors."""

    def __init__(self, summary: Any, finished: str = "finished") -> None:
        super().__init__(f"none of the {len(summary.units)} units {finished}")
        self.summary = summary


#: With the number of units unknown (a real adapter, `--hci`), scan this long: a unit
#: advertises every 50 ms (the emulator) to about 1 s (a slow real one).
TRAY_SCAN_S = 3.0
#: One scan's window while waiting for a known number of units.
_SCAN_STEP_S = 0.5
#: A station, operator or batch name: the records table's column width.
LABEL_MAX_CHARS = 128


async def find_tray(link: Link, *, expected: int | None, timeout_s: float) -> list[FoundUnit]:
    """The units advertising the compass service, sorted by address.

    `expected` known (the emulator's `--units K`): scan until that many are seen or
    `timeout_s` passes; unknown: scan for `min(timeout_s, TRAY_SCAN_S)`. LinkError if none."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + (timeout_s if expected is not None else min(timeout_s, TRAY_SCAN_S))
    found: dict[str, FoundUnit] = {}
    while True:
        window = max(0.05, min(_SCAN_STEP_S if expected else deadline - loop.time(), 10.0))
        for unit in await link.scan(timeout_s=window):
            found.setdefault(unit.address.upper(), unit)
        if (expected is not None and len(found) >= expected) or loop.time() >= deadline:
            break
    if not found:
        raise LinkError(
            f"no unit advertising the compass service found within {timeout_s:g} s on the "
            f"{link.spec.description}"
        )
    return [found[address] for address in sorted(found)]


def unit_file_name(job: str, serial: int, suffix: str) -> str:
    """A unit's file in a tray job's output directory: its serial in 8 hex digits,
    `unit_file_name("stream", 0x0A11, ".csv")` is `stream-00000A11.csv`."""
    return f"{job}-{serial:08X}{suffix}"


def new_batch_id(now: dt.datetime | None = None) -> str:
    """A batch name from the time it started (UTC): `B20261219T190512Z`."""
    return (now or dt.datetime.now(dt.UTC)).strftime("B%Y%m%dT%H%M%SZ")


def check_label(option: str, value: str | None) -> str | None:
    """A station, operator or batch name as given (None stays None); BadInput if unusable."""
    if value is None:
        return None
    text = value.strip()
    if not text or len(text) > LABEL_MAX_CHARS or not text.isprintable():
        raise BadInput(f"{option} {value!r}: a name of 1-{LABEL_MAX_CHARS} printable characters")
    return text
