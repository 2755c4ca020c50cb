"""Live calibrator threading, calibration JSON files and calibration records (SQLite always,
PostgreSQL when COMPASS_STUDIO_TEST_PG_URL is set)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import csv
import datetime as dt
import io
import json
import os
import threading
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from compass_studio.calibration import (
    LiveCalibrator,
    LiveSnapshot,
    QualityReport,
    SampleSelector,
    Verdict,
    calibrate,
)
from compass_studio.files import calfile
from compass_studio.files.calfile import CalFileError, CalibrationFile
from compass_studio.files.records import COLUMNS, RecordStore, default_url, record_from_report
from protocol import Calibration

V_UT = np.array([20.0, -300.0, 60.0])


def _sphere(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    w = np.array([[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]])
    return (50.0 * d) @ w.T + V_UT + rng.normal(scale=0.3, size=d.shape)


@pytest.fixture(scope="module")
def good_report() -> QualityReport:
    sel = SampleSelector()
    sel.offer_many(_sphere(2000, 1))
    report = calibrate(sel.snapshot())
    assert report.accepted
    return report


# --- live calibrator ---------------------------------------------------------------------------


def test_live_refits_run_off_the_callers_thread_and_snapshots_are_immutable() -> None:
    raw = _sphere(1500, 2)
    t = np.arange(len(raw)) / 50.0
    threads: set[str] = set()
    seen: list[int] = []

    def on_snapshot(snap: LiveSnapshot) -> None:
        threads.add(threading.current_thread().name)
        seen.append(snap.sequence)

    with LiveCalibrator(on_snapshot=on_snapshot) as live:
        for k in range(0, len(raw), 10):
            live.feed(raw[k : k + 10], t_s=t[k : k + 10])
            live.wait(timeout_s=30)
        snap = live.wait(timeout_s=30)
    assert snap is not None and snap.report.accepted
    assert threading.current_thread().name not in threads
    assert all(name.startswith("calibration") for name in threads)
    # refits are scheduled on stream time: ~every 0.25 s of samples (30 s -> <= 120)
    print(
        f"\nlive: {len(seen)} refits over 30 s of stream, last took {snap.compute_s * 1e3:.1f} ms"
    )
    assert 20 <= len(seen) <= 121
    assert seen == sorted(seen)
    with pytest.raises(AttributeError):
        snap.report = snap.report  # type: ignore[misc]


def test_live_reset_drops_stale_fits_and_samples() -> None:
    raw = _sphere(600, 3)
    with LiveCalibrator(refit_interval_s=0.0) as live:
        live.feed(raw, t_s=np.arange(600) * 0.02)
        live.wait(timeout_s=30)
        assert live.snapshot is not None and live.accepted is not None
        live.feed(raw[:5] + 500.0, t_s=np.arange(600, 605) * 0.02)  # starts a refit
        live.reset()
        live.wait(timeout_s=30)
        assert live.snapshot is None  # the refit that saw old samples was discarded
        fut = live.feed(raw[:20] + 100.0, t_s=np.arange(20) * 0.02)
        snap = fut.result(timeout=30) if fut else live.refit_now().result(timeout=30)
    assert snap is not None
    assert snap.samples_offered <= 20 and snap.report.verdict is Verdict.REFUSED


async def test_live_with_a_shared_executor_from_asyncio() -> None:
    raw = _sphere(800, 4)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        live = LiveCalibrator(executor=pool)
        live.feed(raw, t_s=np.arange(800) * 0.02)
        snap = await asyncio.wrap_future(live.refit_now())
        live.close()
        assert snap is not None and snap.report.accepted
        assert pool.submit(lambda: 1).result() == 1  # a caller's executor is left running


# --- calibration files -------------------------------------------------------------------------


def test_calfile_round_trip(tmp_path: Path, good_report: QualityReport) -> None:
    created = dt.datetime(2026, 12, 14, 1, 2, 3, tzinfo=dt.UTC)
    cal = CalibrationFile.from_report(
        good_report,
        serial=0x0A11,
        firmware="1.0.0",
        location={"lat_deg": 61.4978, "lon_deg": 23.761},
        created=created,
    )
    path = calfile.save(cal, tmp_path / "unit.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "compass-studio-calibration" and doc["version"] == 1
    assert doc["units"]["offset_ut"] == "uT" and doc["model_equation"] == "Bc = W^-1 (Br - V)"
    assert doc["quality"]["verdict"] == good_report.verdict.value
    back = calfile.load(path)
    assert back == cal
    assert isinstance(back.to_protocol(), Calibration)
    assert bytes(back.to_protocol()) == bytes(good_report.fit.to_protocol())  # type: ignore[union-attr]


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda d: d.update(format="other"), "'format'"),
        (lambda d: d.update(version=2), "newer Compass Studio"),
        (lambda d: d.update(model=5), "'model' must be 4, 7 or 10"),
        (lambda d: d.update(offset_ut=[1, 2]), "'offset_ut' must be a list of 3"),
        (lambda d: d.update(field_ut="52"), "'field_ut' must be a number"),
        (lambda d: d["soft_iron_inverse"][0].__setitem__(1, 0.3), "symmetric"),
        (lambda d: d.update(soft_iron_inverse=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "determinant"),
        (lambda d: d.update(field_ut=150.0), "unit would refuse"),
        (lambda d: d["unit"].update(serial=-1), "'unit.serial'"),
        (lambda d: d.update(created="yesterday"), "ISO 8601"),
        (lambda d: d.update(units={"offset_ut": "mG"}), "'units'"),
        (lambda d: d.update(model=4), "identity for model 4"),
        (lambda d: d.update(model=7), "diagonal for model 7"),
        (lambda d: d.update(fit_error_pct=1e9), r"'fit_error_pct' must be 0\.\.100"),
        (lambda d: d.update(fit_error_pct=-0.5), r"'fit_error_pct' must be 0\.\.100"),
    ],
)
def test_calfile_import_gives_clear_errors(good_report: QualityReport, mutate, words) -> None:  # type: ignore[no-untyped-def]
    doc = calfile.to_dict(CalibrationFile.from_report(good_report, serial=1))
    mutate(doc)
    with pytest.raises(CalFileError, match=words):
        calfile.loads(json.dumps(doc))


def test_calfile_rejects_non_json(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalFileError, match=r"bad\.json: not JSON"):
        calfile.load(bad)
    with pytest.raises(CalFileError, match="cannot read"):
        calfile.load(tmp_path / "missing.json")


# --- records -----------------------------------------------------------------------------------


def _exercise_store(store: RecordStore, report: QualityReport) -> None:
    t0 = dt.datetime(2026, 12, 14, 1, 0, 0, tzinfo=dt.UTC)
    ids = [
        store.add(
            record_from_report(
                report,
                serial=0x0A11,
                firmware="1.0.0",
                created=t0 + dt.timedelta(minutes=i),
                location=(61.5, 23.76, 0.1),
                station="line-1",
            )
        )
        for i in range(3)
    ]
    refused = calibrate(SampleSelector().snapshot())
    store.add(record_from_report(refused, serial=0x0B22, created=t0 + dt.timedelta(hours=1)))
    store.mark_written(ids[-1])
    records = store.list()
    assert len(records) == 4
    assert records[0].serial == 0x0B22 and records[0].verdict == "refused" and records[0].model == 0
    unit = store.list(serial=0x0A11)
    assert [r.id for r in unit] == ids[::-1]
    assert unit[0].written and not unit[1].written
    fit = report.fit
    assert fit is not None
    assert unit[0].offset_ut == pytest.approx(fit.offset_ut)
    assert np.allclose(unit[0].soft_iron_inverse, fit.soft_iron_inverse)
    assert unit[0].gaps_pct == pytest.approx(report.figures.gaps_pct)
    assert unit[0].created == t0 + dt.timedelta(minutes=2)
    assert unit[0].lat_deg == pytest.approx(61.5) and unit[0].station == "line-1"
    buf = io.StringIO()
    assert store.export_csv(buf) == 4
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert list(rows[0].keys()) == list(COLUMNS)
    assert rows[0]["serial"] == str(0x0A11) and rows[-1]["verdict"] == "refused"
    assert float(rows[0]["offset_x_ut"]) == pytest.approx(fit.offset_ut[0])


def test_records_sqlite(tmp_path: Path, good_report: QualityReport) -> None:
    url = f"sqlite:///{tmp_path / 'sub' / 'records.sqlite3'}"
    with RecordStore(url) as store:
        assert store.dialect == "sqlite"
        _exercise_store(store, good_report)
    with RecordStore(url) as again:  # persisted
        assert len(again.list()) == 4
        again.export_csv(tmp_path / "records.csv")
    assert (tmp_path / "records.csv").read_text().startswith("id,serial,")


def test_add_record_writes_what_the_sqlalchemy_store_writes(
    tmp_path: Path, good_report: QualityReport
) -> None:
    """`add_record`'s stdlib path (an existing store at this version) stores every column as
    `RecordStore.add` does; a missing store is created, a corrupt one is a RecordStoreError."""
    import sqlite3

    from compass_studio.files.records import RecordStoreError, add_record

    url = f"sqlite:///{tmp_path / 'records.sqlite3'}"
    record = record_from_report(
        good_report,
        serial=0x0A11,
        firmware="1.2.3",
        written=True,
        location=(61.5, 23.76, 0.1),
        station="bench 2",
        created=dt.datetime(2026, 12, 19, 21, 5, 7, 123456, tzinfo=dt.UTC),
        source="fig8.csv",
        operator="Aino",
        batch="B-7",
    )
    first = add_record(url, record)  # no file yet: SQLAlchemy creates the schema
    with RecordStore(url) as store:
        by_store = store.add(record)
    by_stdlib = add_record(url, record)
    assert (first, by_store, by_stdlib) == (1, 2, 3)
    with sqlite3.connect(tmp_path / "records.sqlite3") as conn:
        rows = conn.execute("SELECT * FROM calibration_records ORDER BY id").fetchall()
    assert rows[1][1:] == rows[2][1:]  # byte for byte, all but the id
    with RecordStore(url) as store:
        back = store.list(newest_first=False)
    assert back[2] == replace(record, id=3) and back[1] == replace(record, id=2)
    broken = tmp_path / "broken.sqlite3"
    broken.write_bytes(b"not a database " * 200)
    with pytest.raises(RecordStoreError, match="record store"):
        add_record(f"sqlite:///{broken}", record)


def test_records_default_url_is_settable(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("COMPASS_STUDIO_RECORDS_URL", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert default_url() == f"sqlite:///{tmp_path / 'compass-studio' / 'records.sqlite3'}"
    monkeypatch.setenv("COMPASS_STUDIO_RECORDS_URL", "sqlite:///:memory:")
    assert default_url() == "sqlite:///:memory:"


@pytest.mark.postgres
def test_records_postgresql(good_report: QualityReport) -> None:
    url = os.environ.get("COMPASS_STUDIO_TEST_PG_URL")
    if not url:
        pytest.skip("COMPASS_STUDIO_TEST_PG_URL not set (scripts/postgres.sh starts a server)")
    table = f"calibration_records_test_{uuid.uuid4().hex[:8]}"
    store = RecordStore(url, table_name=table)
    try:
        assert store.dialect == "postgresql"
        _exercise_store(store, good_report)
    finally:
        store.drop()
        store.close()


def test_recorded_figures_are_in_the_file_and_the_record(good_report: QualityReport) -> None:
    """The one list of kept figures (model.RECORDED_FIGURES) reaches both outputs unchanged."""
    from compass_studio.calibration.model import RECORDED_FIGURES
    from compass_studio.files.records import record_from_report

    quality = calfile.quality_dict(good_report)
    record = record_from_report(good_report, serial=1)
    assert set(RECORDED_FIGURES) <= set(COLUMNS)
    for name in RECORDED_FIGURES:
        value = getattr(good_report.figures, name)
        expected = None if value is None or not np.isfinite(value) else pytest.approx(value)
        assert quality[name] == expected, name
        assert getattr(record, name) == expected, name
