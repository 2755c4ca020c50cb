"""Every test has a deadline: a stalled test ends in bounded time with a clear message.

Runs the stalled cases of tests/stall_cases.py and tests/gui/stall_cases.py in a child pytest
with a 3 s timeout. A stalled test fails and the run goes on (a GUI test stalled on the qasync
loop too: its tasks are cancelled); a GUI test whose loop thread is stuck ends the run with its
name, the stacks and exit status 1, 10 s later (tests/support/timeouts.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DEADLINE_S = 120.0  # a child pytest with a 3 s timeout per test, on a busy machine


def _child_pytest(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "timeout=3", *args]
    return subprocess.run(
        cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=DEADLINE_S, check=False
    )


def test_a_stalled_test_fails_and_the_run_goes_on() -> None:
    proc = _child_pytest("tests/stall_cases.py", "-q")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "Failed: Timeout (>3.0s) from pytest-timeout." in out
    assert "2 failed, 1 passed" in out


def test_a_gui_test_stalled_on_the_qt_loop_fails_and_the_run_goes_on() -> None:
    pytest.importorskip("qasync")
    case = "tests/gui/stall_cases.py::test_waits_forever_on_an_idle_qt_loop"
    proc = _child_pytest(case, "tests/gui/stall_cases.py::test_after_the_stall", "-q")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert f"CancelledError: pytest-timeout: {case} had no result after 3 s" in out
    assert "1 failed, 1 passed" in out


def test_a_gui_test_that_blocks_the_loop_ends_the_run_with_its_name_and_stacks() -> None:
    pytest.importorskip("qasync")
    case = "tests/gui/stall_cases.py::test_blocks_the_qt_loop"
    proc = _child_pytest(case, "tests/gui/stall_cases.py::test_after_the_stall", "-q")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert f"{case}: no result after 3 s, and none 10 s after its tasks were cancelled" in out
    assert "Stack of MainThread" in out and "in test_blocks_the_qt_loop" in out
    assert "passed" not in out  # the run stopped there
