"""What the studio is busy with: the set of running operations and which one the label shows.

Owns `Busy` (the operations) and `BusyTracker` (a count per operation, so concurrent commands,
e.g. a scan finishing while a connect runs, never clear each other). Pure, no Qt; used on the
one asyncio loop (the Qt GUI thread) by `StudioController`.
"""

from __future__ import annotations

import collections
import contextlib
import enum
from collections.abc import Iterator


class Busy(enum.Enum):
    """A long-running command; the value is the text the status label shows."""

    NONE = ""
    SCANNING = "scanning"
    CONNECTING = "connecting"
    STARTING = "starting stream"
    WRITING = "writing calibration"
    DISCONNECTING = "disconnecting"
    BATCH = "running a batch"


#: Most important first: the label shows the first one running.
BUSY_PRIORITY: tuple[Busy, ...] = (
    Busy.WRITING,
    Busy.DISCONNECTING,
    Busy.CONNECTING,
    Busy.STARTING,
    Busy.SCANNING,
    Busy.BATCH,
)


class BusyTracker:
    """Counts running operations; `current` is the most important one (Busy.NONE if idle)."""

    def __init__(self) -> None:
        self._running: collections.Counter[Busy] = collections.Counter()

    def enter(self, op: Busy) -> None:
        if op is Busy.NONE:
            raise ValueError("Busy.NONE is not an operation")
        self._running[op] += 1

    def leave(self, op: Busy) -> None:
        if self._running[op] <= 0:
            raise ValueError(f"{op.name} is not running")
        self._running[op] -= 1
        if self._running[op] == 0:
            del self._running[op]

    @contextlib.contextmanager
    def running(self, op: Busy) -> Iterator[None]:
        """`op` counts as running for the duration of the block (also when it raises)."""
        self.enter(op)
        try:
            yield
        finally:
            self.leave(op)

    def is_running(self, op: Busy) -> bool:
        return self._running[op] > 0

    @property
    def active(self) -> frozenset[Busy]:
        return frozenset(self._running)

    @property
    def current(self) -> Busy:
        for op in BUSY_PRIORITY:
            if self._running[op] > 0:
                return op
        return Busy.NONE
