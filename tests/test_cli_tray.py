"""A tray of units through one adapter: `calibrate --all` and `stream --all` (the CLI as a
subprocess, and the jobs in-process where a unit must drop out)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from compass_studio.files.records import RecordStore
from tests.support.cli import run_cli
from tests.support.tray import tray_losing_a_unit

SINGLE_UNIT_KEYS = {
    "verdict", "model", "fit_error_pct", "rms_uT", "gaps_pct", "variance_pct", "wobble_pct",
    "field_uT", "hard_iron_uT", "soft_iron", "written", "predicted_heading_error_deg",
    "predicted_heading_rms_deg",
}  # fmt: skip
BATCH_KEYS = {"batch", "units", "good", "acceptable", "poor", "refused", "written", "failed"}


def _lines(stdout: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in stdout.splitlines()]


def test_calibrate_all_reports_every_unit_then_the_batch_and_stores_labelled_records(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'r.sqlite3'}"
    proc, _ = run_cli(
        "calibrate", "--all", "--sim", "--units", "3", "--duration", "12", "--write",
        "--station", "line-3", "--operator", "ana", "--batch", "B-7", "--records", url, "--json",
        timeout_s=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    *units, batch = _lines(proc.stdout)
    assert len(units) == 3
    assert {u["serial"] for u in units} == {0x0A11, 0x0A12, 0x0A13}
    assert len({u["address"] for u in units}) == 3
    for unit in units:
        assert SINGLE_UNIT_KEYS | {"address", "serial", "received", "lost"} <= set(unit)
        assert "batch" not in unit and "error" not in unit
        assert isinstance(unit["received"], int) and isinstance(unit["lost"], int)
        assert unit["received"] > 0
    # each unit has its own board: their hard irons differ by far more than the fit's error
    offsets = [tuple(u["hard_iron_uT"]) for u in units if u["hard_iron_uT"]]
    assert len(set(offsets)) == len(offsets) == 3
    assert set(batch) == BATCH_KEYS and "address" not in batch
    assert batch["batch"] == "B-7" and batch["units"] == 3 and batch["failed"] == 0
    verdicts = [u["verdict"] for u in units]
    assert sum(batch[v] for v in ("good", "acceptable", "poor", "refused")) == 3
    assert batch["written"] == sum(u["written"] for u in units)
    assert batch["written"] == sum(v in ("good", "acceptable") for v in verdicts)
    with RecordStore(url) as store:
        stored = store.list(batch="B-7")
    assert sorted(r.serial for r in stored) == [0x0A11, 0x0A12, 0x0A13]
    assert {(r.station, r.operator, r.batch) for r in stored} == {("line-3", "ana", "B-7")}


def test_stream_all_writes_one_file_per_unit_named_by_serial(tmp_path: Path) -> None:
    proc, _ = run_cli(
        "stream", "--all", "--sim", "--units", "2", "--rate", "50", "--mode", "raw",
        "--link-interval-ms", "7.5", "--duration", "4", "--out", tmp_path, "--json",
        timeout_s=180,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    *units, tray = _lines(proc.stdout)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "stream-00000A11.csv",
        "stream-00000A12.csv",
    ]
    assert {u["serial"] for u in units} == {0x0A11, 0x0A12}
    for unit in units:
        rows = [
            line
            for line in Path(unit["out"]).read_text().splitlines()[1:]
            if line and not line.startswith("#") and not line.startswith("t_s")
        ]
        assert unit["received"] > 100 and len(rows) > 100
        assert {"received", "lost", "rate_hz", "latency_ms_p99", "gaps"} <= set(unit)
        assert "batch" not in unit
    assert tray["units"] == 2 and tray["failed"] == 0
    assert tray["received"] == sum(u["received"] for u in units)


@pytest.mark.parametrize(
    "args, message",
    [
        (["calibrate", "--all", "--sim", "--units", "0"], "1-64 units"),
        (["calibrate", "--sim", "--units", "3"], "--units needs --sim and --all"),
        (["calibrate", "--all", "--units", "3", "--hci", "tcp-client:127.0.0.1:9"], "--units"),
        (["calibrate", "--all", "--sim", "--address", "C1:DE:00:00:0A:11"], "not --address"),
        (["calibrate", "--all", "--sim", "--out", "x.json"], "not --out"),
        (["calibrate", "--sim", "--station", "s"], "--station needs --all or --report"),
        (["calibrate", "--sim", "--batch", "b"], "--batch needs --all"),
        (["calibrate", "--all", "--sim", "--operator", " "], "--operator"),
        (["stream", "--all", "--sim", "--rate", "50", "--out", "no-such-dir"], "directory"),
    ],
)
def test_bad_tray_arguments_are_bad_input(tmp_path: Path, args: list[str], message: str) -> None:
    store = ["--records", f"sqlite:///{tmp_path / 'r.sqlite3'}"] if args[0] == "calibrate" else []
    proc, _ = run_cli(*args, *store, timeout_s=60)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert message in line and proc.stdout == ""


async def test_a_unit_that_drops_out_is_one_error_line_and_the_others_go_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from compass_studio.device.link import LinkSpec
    from compass_studio.jobs import calibrate_all
    from compass_studio.jobs.calibrate_all import CalibrateAllOptions, run_calibrate_all

    spec = LinkSpec(sim=True, scenario="figure-eight", units=3, link_interval_ms=7.5)
    monkeypatch.setattr(
        calibrate_all, "open_link", lambda s: tray_losing_a_unit(s, victim=1, after_s=4.0)
    )
    reported: list[Any] = []
    summary = await run_calibrate_all(
        CalibrateAllOptions(
            link=spec,
            expected_units=3,
            duration_s=10.0,
            records_url=f"sqlite:///{tmp_path / 'r.sqlite3'}",
            batch="drop",
        ),
        on_unit=reported.append,
    )
    assert len(reported) == 3 and len(summary.units) == 3
    lines = {u.address: calibrate_all.unit_json(u) for u in summary.units}
    lost = lines["C1:DE:00:00:0A:12"]
    assert "error" in lost and "verdict" not in lost and lost["received"] > 0
    for address in ("C1:DE:00:00:0A:11", "C1:DE:00:00:0A:13"):
        assert "error" not in lines[address] and lines[address]["verdict"]
    assert calibrate_all.batch_json(summary)["failed"] == 1
    with RecordStore(f"sqlite:///{tmp_path / 'r.sqlite3'}") as store:
        assert sorted(r.serial for r in store.list(batch="drop")) == [0x0A11, 0x0A13]


def test_calibrate_all_over_hci_finds_every_unit_that_serve_offers(tmp_path: Path) -> None:
    """A real adapter's case: the number of units is not known, one scan finds them."""
    import subprocess
    import sys

    with subprocess.Popen(  # closes its pipe on the way out
        [sys.executable, "-m", "firmware_sim", "serve", "--hci", "tcp-server:127.0.0.1:0",
         "--scenario", "figure-eight", "--units", "3", "--seed", "5", "--interval-ms", "7.5"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    ) as serve:  # fmt: skip
        try:
            assert serve.stdout is not None
            line = serve.stdout.readline().strip()
            assert line.startswith("listening on tcp-server:"), line
            moniker = line.replace("listening on tcp-server:", "tcp-client:")
            url = f"sqlite:///{tmp_path / 'r.sqlite3'}"
            proc, _ = run_cli(
                "calibrate", "--all", "--hci", moniker, "--duration", "8", "--station", "hci",
                "--records", url, "--json", timeout_s=240,
            )  # fmt: skip
        finally:
            serve.terminate()
            serve.wait(timeout=30)
    assert proc.returncode == 0, proc.stderr
    *units, batch = _lines(proc.stdout)
    assert sorted(u["serial"] for u in units) == [0x0A11, 0x0A12, 0x0A13]
    assert all("verdict" in u and "error" not in u for u in units)
    assert batch["units"] == 3 and batch["failed"] == 0 and batch["written"] == 0
    with RecordStore(url) as store:
        assert {(r.serial, r.station) for r in store.list()} == {
            (0x0A11, "hci"), (0x0A12, "hci"), (0x0A13, "hci"),
        }  # fmt: skip
