"""`compass-studio` on a machine without a Bluetooth stack: one line saying what is missing and
what to do (the original error kept in parentheses), exit status 1.

The installed console script runs with bleak pointed at a system D-Bus that does not exist
(Linux only: elsewhere bleak does not use D-Bus).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from compass_studio.cli import NO_BLUETOOTH_STACK
from tests.support.cli import console_script

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="BlueZ over the system D-Bus is Linux only"
)


def _run_without_dbus(*args: str) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "DBUS_SYSTEM_BUS_ADDRESS": "unix:path=/nonexistent",
        "PYTHONWARNINGS": "error::DeprecationWarning",
    }
    return subprocess.run(
        [console_script(), *args], capture_output=True, text=True, timeout=60, env=env
    )


@pytest.mark.parametrize("command", ["scan", "stream"])
def test_no_system_bus_says_what_is_missing(command: str, tmp_path: Path) -> None:
    extra = ["--rate", "10", "--out", str(tmp_path / "h.csv")] if command == "stream" else []
    proc = _run_without_dbus(command, "--timeout", "1", *extra)
    lines = proc.stderr.splitlines()
    print(f"\ncompass-studio {command} without D-Bus: status {proc.returncode}: {lines}")
    assert proc.returncode == 1
    assert len(lines) == 1
    line = lines[0]
    assert line.startswith(f"compass-studio: error: {NO_BLUETOOTH_STACK} (")
    assert "D-Bus" in line and "--sim" in line
    # the original error text is kept, in parentheses
    assert line.endswith(": No such file or directory)")
    assert "cannot scan on the OS Bluetooth stack" in line
    assert proc.stdout == ""
    assert not (tmp_path / "h.csv").exists()
