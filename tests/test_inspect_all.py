"""`inspect --all`: every unit of a tray inspected at once through one adapter (the CLI as a
subprocess, and the job in-process where a unit must drop out)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from tests.support.cli import run_cli
from tests.support.tray import tray_losing_a_unit

#: every key of the single-unit `inspect --json` object
SINGLE_UNIT_KEYS = {
    "verdict", "segments", "flagged_pct", "field_uT_median", "dip_deg_median",
    "expected_field_uT", "expected_dip_deg", "baseline_field_uT", "baseline_dip_deg",
    "samples", "duration_s", "calibration",
}  # fmt: skip
UNIT_KEYS = SINGLE_UNIT_KEYS | {"address", "serial", "received", "lost"}
BATCH_KEYS = {"batch", "units", "flagged", "clean", "failed"}
SEGMENT_COLUMNS = ["start_s", "end_s", "field_dev_uT_max", "dip_dev_deg_max", "kind"]
SERIALS = [0x0A11, 0x0A12, 0x0A13]


def _lines(stdout: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in stdout.splitlines()]


def test_inspect_all_reports_every_unit_then_the_batch_with_a_file_per_serial(
    tmp_path: Path,
) -> None:
    csv_dir = tmp_path / "segments"  # not there yet: created
    report_dir = tmp_path / "reports"
    report_dir.mkdir()
    # each unit's hard iron steps by 60 uT (its own direction) 3 s into its clock, inside the
    # stream: a change of |B| the inspection flags on the units where it projects onto |B|
    proc, _ = run_cli(
        "inspect", "--all", "--sim", "--units", "3", "--duration", "5",
        "--hard-iron-step", "60@3", "--csv", csv_dir, "--report", report_dir,
        "--batch", "QA-1", "--station", "line-2", "--json",
        timeout_s=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    *units, batch = _lines(proc.stdout)
    assert len(units) == 3
    assert sorted(u["serial"] for u in units) == SERIALS
    assert len({u["address"] for u in units}) == 3
    for unit in units:
        assert set(unit) >= UNIT_KEYS
        assert "batch" not in unit and "error" not in unit
        assert isinstance(unit["received"], int) and isinstance(unit["lost"], int)
        assert unit["received"] >= unit["samples"] > 0
        name = f"inspect-{unit['serial']:08X}"
        assert unit["csv"] == str(csv_dir / f"{name}.csv")
        assert unit["report"] == str(report_dir / f"{name}.pdf")
        with open(unit["csv"], newline="") as handle:
            header, *rows = list(csv.reader(handle))
        assert header == SEGMENT_COLUMNS
        assert len(rows) == len(unit["segments"])
        assert [row[4] for row in rows] == [seg["kind"] for seg in unit["segments"]]
        assert (report_dir / f"{name}.pdf").read_bytes().startswith(b"%PDF")
        assert (report_dir / f"{name}.csv").stat().st_size > 0  # the report's CSV beside
    assert sorted(p.name for p in csv_dir.iterdir()) == [f"inspect-{s:08X}.csv" for s in SERIALS]
    assert any(u["segments"] for u in units)  # the step was seen: the files hold rows
    assert set(batch) == BATCH_KEYS
    assert batch == {
        "batch": "QA-1",
        "units": 3,
        "flagged": sum(u["verdict"] == "flagged" for u in units),
        "clean": sum(u["verdict"] == "clean" for u in units),
        "failed": 0,
    }


def test_inspect_all_without_json_prints_a_line_per_unit_and_the_batch(tmp_path: Path) -> None:
    proc, _ = run_cli(
        "inspect", "--all", "--sim", "--units", "2", "--duration", "3", timeout_s=180
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    *units, batch = proc.stdout.splitlines()
    assert [u.split("\t")[2] for u in units] == ["0x00000A11", "0x00000A12"]
    assert all("clean" in u or "flagged" in u for u in units)
    assert batch.startswith("batch B") and "2 units" in batch and "0 failed" in batch


@pytest.mark.parametrize(
    "args, message",
    [
        (["--csv", "a-file.csv"], "--csv names a directory"),
        (["--report", "a-file.csv"], "--report names a directory"),
        (["--csv", "out", "--report", "out"], "name one directory"),
        (["--csv", "no-such-dir/out"], "cannot create the directory"),
        (["--calibration", "a-file.csv"], "each unit's own calibration"),
        (["--address", "C1:DE:00:00:0A:11"], "not --address"),
        (["--rate", "0"], "1-200 Hz"),
        (["--operator", " "], "--operator"),
        (["--units", "65"], "1-64 units"),
    ],
)
def test_bad_tray_arguments_are_bad_input(tmp_path: Path, args: list[str], message: str) -> None:
    (tmp_path / "a-file.csv").write_text("not a directory\n")
    full = [str(tmp_path / a) if a in ("a-file.csv", "out", "no-such-dir/out") else a for a in args]
    proc, _ = run_cli("inspect", "--all", "--sim", "--units", "2", *full, timeout_s=60)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert message in line and proc.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file.csv"]  # nothing created


@pytest.mark.parametrize(
    "args, message",
    [
        (["--sim", "--units", "3"], "--units needs --sim and --all"),
        (["--sim", "--batch", "b"], "--batch needs --all"),
        (["--all", "--units", "3", "--hci", "tcp-client:127.0.0.1:9"], "--units"),
    ],
)
def test_tray_options_without_a_tray_are_bad_input(args: list[str], message: str) -> None:
    proc, _ = run_cli("inspect", *args, timeout_s=60)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert message in line and proc.stdout == ""


def test_no_unit_is_exit_1_and_leaves_no_directory(tmp_path: Path) -> None:
    proc, _ = run_cli(
        "inspect", "--all", "--hci", "tcp-client:127.0.0.1:1", "--duration", "2",
        "--csv", tmp_path / "new", timeout_s=60,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and proc.stdout == ""
    assert not (tmp_path / "new").exists()


async def test_a_unit_that_drops_out_is_one_error_line_and_the_others_go_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from compass_studio.device.link import LinkSpec
    from compass_studio.jobs import inspect_all
    from compass_studio.jobs.inspect import InspectOptions, summary_json
    from compass_studio.jobs.inspect_all import InspectAllOptions, run_inspect_all

    spec = LinkSpec(sim=True, units=3, link_interval_ms=7.5)
    monkeypatch.setattr(
        inspect_all, "open_link", lambda s: tray_losing_a_unit(s, victim=1, after_s=4.0)
    )
    reported: list[Any] = []
    summary = await run_inspect_all(
        InspectAllOptions(
            link=spec,
            inspect=InspectOptions(link=spec, duration_s=7.0),
            expected_units=3,
            csv_dir=tmp_path,
            batch="drop",
        ),
        on_unit=reported.append,
    )
    assert len(reported) == 3 and len(summary.units) == 3
    lines = {u.address: inspect_all.unit_json(u) for u in summary.units}
    lost = lines["C1:DE:00:00:0A:12"]
    assert "error" in lost and "verdict" not in lost
    assert lost["serial"] == 0x0A12 and lost["received"] > 0
    for unit in summary.units:
        if unit.address != "C1:DE:00:00:0A:12":
            assert unit.summary is not None and unit.error is None
            line = lines[unit.address]
            assert set(summary_json(unit.summary)) | {"address", "serial"} <= set(line)
            assert line["received"] > 0
    assert inspect_all.batch_json(summary) == {
        "batch": "drop",
        "units": 3,
        "flagged": summary.count("flagged"),
        "clean": summary.count("clean"),
        "failed": 1,
    }
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "inspect-00000A11.csv",
        "inspect-00000A13.csv",
    ]


async def test_a_file_that_cannot_be_written_keeps_every_line_and_fails_the_job(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from compass_studio.device.link import LinkSpec
    from compass_studio.jobs import inspect_all
    from compass_studio.jobs.errors import JobFailed
    from compass_studio.jobs.inspect import InspectOptions
    from compass_studio.jobs.inspect_all import InspectAllOptions, OutputsNotWritten

    def disk_full(summary: Any, options: InspectOptions) -> Any:
        raise JobFailed(f"cannot write {options.csv_out}: No space left on device")

    monkeypatch.setattr(inspect_all, "write_outputs", disk_full)
    spec = LinkSpec(sim=True, units=2)
    reported: list[Any] = []
    with pytest.raises(OutputsNotWritten, match="2 unit") as raised:
        await inspect_all.run_inspect_all(
            InspectAllOptions(
                link=spec,
                inspect=InspectOptions(link=spec, duration_s=2.0),
                expected_units=2,
                csv_dir=tmp_path,
            ),
            on_unit=reported.append,
        )
    assert raised.value.exit_code == 1
    lines = [inspect_all.unit_json(u) for u in raised.value.summary.units]
    assert len(reported) == 2 and len(lines) == 2
    for line in lines:
        assert line["verdict"] in ("clean", "flagged") and line["csv"] is None
        assert "No space left on device" in line["output_error"]
    assert inspect_all.batch_json(raised.value.summary)["failed"] == 0


def test_inspect_all_over_hci_finds_every_unit_that_serve_offers(tmp_path: Path) -> None:
    """A real adapter's case: the number of units is not known, one scan finds them."""
    import subprocess
    import sys

    with subprocess.Popen(  # closes its pipe on the way out
        [sys.executable, "-m", "firmware_sim", "serve", "--hci", "tcp-server:127.0.0.1:0",
         "--units", "2", "--seed", "5", "--interval-ms", "7.5"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    ) as serve:  # fmt: skip
        try:
            assert serve.stdout is not None
            line = serve.stdout.readline().strip()
            assert line.startswith("listening on tcp-server:"), line
            moniker = line.replace("listening on tcp-server:", "tcp-client:")
            proc, _ = run_cli(
                "inspect", "--all", "--hci", moniker, "--duration", "3", "--csv", tmp_path,
                "--json", timeout_s=180,
            )  # fmt: skip
        finally:
            serve.terminate()
            serve.wait(timeout=30)
    assert proc.returncode == 0, proc.stderr
    *units, batch = _lines(proc.stdout)
    assert sorted(u["serial"] for u in units) == SERIALS[:2]
    assert all(set(u) >= UNIT_KEYS and "error" not in u for u in units)
    assert batch["units"] == 2 and batch["failed"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "inspect-00000A11.csv",
        "inspect-00000A12.csv",
    ]
