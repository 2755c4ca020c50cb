"""Shared pytest options: long runs and real-hardware tests are opt-in.

- `--slow` runs tests marked `slow` (soak, 60 s streams, big fuzz budgets).
- `--hardware` runs tests marked `hardware` (a real Bluetooth adapter and an Oloni unit).
Skipped tests are reported as skipped with the reason, never counted as passed.

Every test has a deadline (`timeout` in pyproject.toml, pytest-timeout). Outside tests/gui it
uses SIGALRM: the stalled test fails with "Timeout (>N s)" and the run goes on. Under qasync a
stalled GUI test waits inside Qt's event loop, where no Python code runs to receive that
signal, so tests/gui use pytest-timeout's thread method: a watchdog thread prints the test's
name and every thread's stack, and ends the run with exit status 1.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import pytest_timeout

GUI_TESTS = Path(__file__).parent / "gui"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--slow", action="store_true", help="also run long tests marked slow")
    parser.addoption(
        "--hardware", action="store_true", help="also run tests that need a real radio and unit"
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for marker, option, reason in (
        ("slow", "--slow", "long run: opt in with --slow"),
        ("hardware", "--hardware", "needs a Bluetooth adapter and an Oloni unit: --hardware"),
    ):
        if config.getoption(option):
            continue
        skip = pytest.mark.skip(reason=reason)
        for item in items:
            if marker in item.keywords:
                item.add_marker(skip)


def _timeout_and_exit(item: pytest.Item, settings: pytest_timeout.Settings) -> None:
    item.config.get_terminal_writer().line(
        f"\n{item.nodeid}: no result after {settings.timeout:g} s (pytest-timeout, thread "
        "method: a GUI test; the stacks follow and the run stops)"
    )
    pytest_timeout.timeout_timer(item, settings)


def pytest_timeout_set_timer(item: pytest.Item, settings: pytest_timeout.Settings) -> bool | None:
    """tests/gui: the thread method, which interrupts a blocked Qt loop too."""
    if settings.method != "signal" or GUI_TESTS not in item.path.parents:
        return None  # pytest-timeout's own timer
    timer = threading.Timer(settings.timeout, _timeout_and_exit, (item, settings))
    timer.name = f"pytest-timeout {item.nodeid}"
    timer.daemon = True

    def cancel() -> None:
        timer.cancel()
        timer.join()

    item.cancel_timeout = cancel  # type: ignore[attr-defined]  # read by pytest-timeout
    timer.start()
    return True
