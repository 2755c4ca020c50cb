"""A pytest plugin (loaded by tests/conftest.py): the deadline of the GUI tests under qasync.

Every test has a deadline (`timeout` in pyproject.toml, pytest-timeout). Outside tests/gui
pytest-timeout's signal method is used: SIGALRM interrupts the stalled test, which fails with
"Timeout (>N s)", and the run goes on. A GUI test stalled under qasync waits inside Qt's event
loop, where no Python code runs to receive that signal (and an exception raised in a Qt slot
would be swallowed), so tests/gui get this watchdog thread instead, in two steps:

1. At the deadline it asks every running event loop (thread-safely) to cancel its tasks with the
   message "pytest-timeout: ... no result after N s": the test fails with that CancelledError
   at the `await` where it stalled, and the run goes on.
2. If the test has still not finished `grace_s(N)` later (the loop's own thread is stuck, so
   the cancel never ran), it prints the test's name and every thread's stack and ends the run
   with exit status 1 (pytest-timeout's thread method).

Runs in pytest's main thread (the hooks) and in the watchdog's timer threads.
"""

from __future__ import annotations

import asyncio
import gc
import threading
from pathlib import Path

import pytest
import pytest_timeout

GUI_TESTS = Path(__file__).resolve().parent.parent / "gui"


def grace_s(timeout_s: float) -> float:
    """How long after the deadline a test that ignored its cancel may take before the run ends."""
    return max(10.0, timeout_s / 5)


def _cancel_every_task(loop: asyncio.AbstractEventLoop, message: str) -> None:
    for task in asyncio.all_tasks(loop):
        task.cancel(message)


class GuiWatchdog:
    """Step 1 at the deadline, step 2 after the grace period; `cancel()` when the test ended."""

    def __init__(self, item: pytest.Item, settings: pytest_timeout.Settings) -> None:
        self.item = item
        self.settings = settings
        self._lock = threading.Lock()
        self._cancelled = False
        self._timer = self._start(settings.timeout, self._cancel_the_test)

    def _start(self, delay_s: float, action: object) -> threading.Timer:
        timer = threading.Timer(delay_s, action)  # type: ignore[arg-type]
        timer.name = f"pytest-timeout {self.item.nodeid}"
        timer.daemon = True
        timer.start()
        return timer

    def _cancel_the_test(self) -> None:
        timeout_s = self.settings.timeout
        message = f"pytest-timeout: {self.item.nodeid} had no result after {timeout_s:g} s"
        loops = [
            obj
            for obj in gc.get_objects()
            if isinstance(obj, asyncio.AbstractEventLoop) and obj.is_running()
        ]
        for loop in loops:
            loop.call_soon_threadsafe(_cancel_every_task, loop, message)
        with self._lock:
            if not self._cancelled:
                self._timer = self._start(grace_s(timeout_s), self._end_the_run)

    def _end_the_run(self) -> None:
        self.item.config.get_terminal_writer().line(
            f"\n{self.item.nodeid}: no result after {self.settings.timeout:g} s, and none "
            f"{grace_s(self.settings.timeout):g} s after its tasks were cancelled (the event "
            "loop's thread is stuck): the stacks follow and the run stops"
        )
        pytest_timeout.timeout_timer(self.item, self.settings)

    def cancel(self) -> None:
        with self._lock:
            self._cancelled = True
            timer = self._timer
        timer.cancel()
        if timer is not threading.current_thread():
            timer.join()


@pytest.hookimpl(optionalhook=True)  # `-p no:timeout` switches deadlines off altogether
def pytest_timeout_set_timer(item: pytest.Item, settings: pytest_timeout.Settings) -> bool | None:
    """tests/gui: the two-step watchdog; elsewhere pytest-timeout's own timer."""
    if settings.method != "signal" or GUI_TESTS not in item.path.resolve().parents:
        return None
    watchdog = GuiWatchdog(item, settings)
    item.cancel_timeout = watchdog.cancel  # type: ignore[attr-defined]  # read by pytest-timeout
    return True
