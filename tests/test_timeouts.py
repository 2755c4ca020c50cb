"""Every test has a deadline: a stalled test ends in bounded time with a clear message.

Runs the stalled cases of tests/stall_cases.py and tests/gui/stall_cases.py in a child pytest
with a 3 s timeout. Outside tests/gui the stalled test fails and the run goes on; a GUI test
stalled inside the qasync (Qt) loop ends the run with its name, the stacks and exit status 1.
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


@pytest.mark.parametrize(
    "case", ["test_waits_forever_on_an_idle_qt_loop", "test_blocks_the_qt_loop"]
)
def test_a_stalled_gui_test_ends_the_run_with_its_name_and_stacks(case: str) -> None:
    pytest.importorskip("qasync")
    proc = _child_pytest(f"tests/gui/stall_cases.py::{case}", "-q")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert f"stall_cases.py::{case}: no result after 3 s (pytest-timeout" in out
    assert "Stack of MainThread" in out  # where the loop's thread was (Qt's exec when idle)
