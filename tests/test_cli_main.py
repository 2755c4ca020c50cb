"""The console script itself: help for every command, the GUI entry, usage errors."""

from __future__ import annotations

import pytest

from tests.support.cli import run_cli


def test_help_lists_every_command() -> None:
    proc, _ = run_cli("--help")
    assert proc.returncode == 0
    for command in ("scan", "stream", "calibrate", "replay"):
        assert command in proc.stdout


@pytest.mark.parametrize(
    ("command", "options"),
    [
        ("scan", ["--sim", "--hci", "--timeout", "--json"]),
        (
            "stream",
            [
                "--sim",
                "--hci",
                "--address",
                "--rate",
                "--filter",
                "--accel",
                "--mode",
                "--duration",
                "--out",
                "--json",
                "--scenario",
                "--seed",
                "--link-interval-ms",
            ],
        ),
        (
            "calibrate",
            ["--sim", "--hci", "--input", "--duration", "--location", "--write", "--out", "--json"],
        ),
        ("replay", ["--out", "--filter", "--tilt", "--calibration", "--rate"]),
    ],
)
def test_command_options_match_the_contract(command: str, options: list[str]) -> None:
    proc, _ = run_cli(command, "--help")
    assert proc.returncode == 0, proc.stderr
    for option in options:
        assert option in proc.stdout, f"{command} {option} missing"


def test_usage_errors_exit_2() -> None:
    proc, _ = run_cli("replay")
    assert proc.returncode == 2
    proc, _ = run_cli("stream", "--sim", "--rate", "50", "--out", "x.csv", "--filter", "maybe")
    assert proc.returncode == 2
    assert "expected on or off" in proc.stderr
    proc, _ = run_cli("stream", "--sim", "--rate", "50", "--out", "x.csv", "--accel", "g")
    assert proc.returncode == 2
