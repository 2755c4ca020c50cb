"""Shared pytest options: long runs and real-hardware tests are opt-in.

- `--slow` runs tests marked `slow` (soak, 60 s streams, big fuzz budgets).
- `--hardware` runs tests marked `hardware` (a real Bluetooth adapter and an Oloni unit).
Skipped tests are reported as skipped with the reason, never counted as passed.

Every test has a deadline (`timeout` in pyproject.toml, pytest-timeout); the GUI tests under
qasync get the watchdog of tests/support/timeouts.py, loaded here. Every test has its own
calibration-record store (a job run without `--records` stores its record there, never in the
user's data directory).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

pytest_plugins = ["tests.support.timeouts"]


@pytest.fixture(autouse=True)
def _private_record_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setenv("COMPASS_STUDIO_RECORDS_URL", f"sqlite:///{tmp_path / 'records.sqlite3'}")
    yield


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
