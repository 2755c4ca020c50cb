"""`compass-studio records` through the installed console script: list newest first, filter by
serial, export CSV atomically, clear errors for a bad URL or serial."""

from __future__ import annotations

import csv
import datetime as dt
import json
from pathlib import Path

import pytest

from compass_studio.calibration.records import COLUMNS, CalibrationRecord, RecordStore
from tests.support.cli import run_cli

T0 = dt.datetime(2026, 12, 1, 8, 0, tzinfo=dt.UTC)
IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _record(
    serial: int | None, minutes: int, verdict: str, fit_error_pct: float
) -> CalibrationRecord:
    return CalibrationRecord(
        serial=serial,
        firmware="1.0.0",
        created=T0 + dt.timedelta(minutes=minutes),
        model=10,
        offset_ut=(10.0 + minutes, -5.0, 2.5),
        soft_iron_inverse=IDENTITY,
        field_ut=50.0 + minutes,
        fit_error_pct=fit_error_pct,
        rms_residual_ut=0.3,
        gaps_pct=2.0,
        variance_pct=1.0,
        wobble_pct=0.5,
        sample_count=400 + minutes,
        verdict=verdict,
        written=verdict == "good",
    )


@pytest.fixture()
def store_url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'records.sqlite3'}"
    with RecordStore(url) as store:
        # stored out of time order: the listing must sort by `created`, not by insertion
        store.add(_record(0x0A11, 5, "good", 0.4))
        store.add(_record(0x0B22, 20, "poor", 3.5))
        store.add(_record(0x0A11, 1, "refused", 9.0))
        store.add(_record(None, 10, "good", 0.8))
    return url


def test_records_json_newest_first_and_by_serial(store_url: str) -> None:
    proc, wall_s = run_cli("records", "--records", store_url, "--json")
    assert proc.returncode == 0, proc.stderr
    records = json.loads(proc.stdout)["records"]
    print(f"records --json: {len(records)} records in {wall_s:.2f} s")
    assert [r["created"] for r in records] == sorted((r["created"] for r in records), reverse=True)
    assert [r["sample_count"] for r in records] == [420, 410, 405, 401]
    assert records[0]["serial"] == 0x0B22 and records[0]["verdict"] == "poor"
    assert records[1]["serial"] is None
    assert records[2]["offset_ut"] == [15.0, -5.0, 2.5]
    assert records[2]["soft_iron_inverse"] == [list(row) for row in IDENTITY]
    assert records[2]["fit_error_pct"] == pytest.approx(0.4) and records[2]["written"] is True

    proc, _ = run_cli("records", "--records", store_url, "--serial", "0x0A11", "--json")
    assert proc.returncode == 0, proc.stderr
    one_unit = json.loads(proc.stdout)["records"]
    assert [r["verdict"] for r in one_unit] == ["good", "refused"]
    assert {r["serial"] for r in one_unit} == {0x0A11}

    proc, _ = run_cli("records", "--records", store_url, "--serial", str(0x0B22))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1 and "0x00000B22" in lines[0] and "poor" in lines[0]


def test_records_csv_export(store_url: str, tmp_path: Path) -> None:
    out = tmp_path / "export.csv"
    proc, _ = run_cli("records", "--records", store_url, "--csv", out, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == {"exported": 4, "csv": str(out)}
    with out.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == list(COLUMNS)
    assert [int(r["sample_count"]) for r in rows] == [401, 405, 410, 420]  # oldest first
    assert rows[2]["serial"] == "" and rows[0]["serial"] == str(0x0A11)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file

    proc, _ = run_cli("records", "--records", store_url, "--serial", "0xB22", "--csv", out)
    assert proc.returncode == 0, proc.stderr
    assert "exported 1 records" in proc.stdout
    assert len(out.read_text().splitlines()) == 2  # header + the one record, replaced whole


def test_records_empty_store_and_bad_input(tmp_path: Path) -> None:
    empty = f"sqlite:///{tmp_path / 'empty.sqlite3'}"
    proc, _ = run_cli("records", "--records", empty)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "no calibration records"

    proc, _ = run_cli("records", "--records", "not a url")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "not a database URL" in proc.stderr

    proc, _ = run_cli("records", "--records", empty, "--serial", "twelve")
    assert proc.returncode == 2 and "not a serial number" in proc.stderr

    missing = tmp_path / "no-such-dir" / "x.csv"
    proc, _ = run_cli("records", "--records", empty, "--csv", missing)
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert not missing.parent.exists()
