"""Heavy imports are paid only by the commands that need them (the installed console script,
its imports listed by `python -X importtime`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from compass_studio.files.recording import write_raw_recording
from compass_studio.files.records import RecordStore
from firmware_sim.world.physics import simulate
from tests.support.cli import console_script, raw_from_sim

HEAVY = ("scipy", "sqlalchemy", "reportlab")


def imported_modules(*args: str | os.PathLike[str]) -> tuple[set[str], str]:
    """Every module the console script imports for `compass-studio ARGS`, and its stdout."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", console_script(), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = {
        line.rsplit("|", 1)[1].strip()
        for line in proc.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }
    assert "compass_studio.cli" in names  # the listing is real
    return names, proc.stdout


def heavy_among(names: set[str], packages: tuple[str, ...] = HEAVY) -> set[str]:
    return {n for n in names if n.split(".", 1)[0] in packages}


def test_help_imports_no_heavy_package() -> None:
    names, out = imported_modules("--help")
    assert "calibrate" in out
    assert heavy_among(names) == set()


def test_scan_imports_no_heavy_package() -> None:
    names, out = imported_modules("scan", "--sim", "--json")
    assert json.loads(out.splitlines()[-1])["units"]
    assert heavy_among(names) == set()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=20.0, seed=3, noise_ut=0.35)
    path = tmp_path_factory.mktemp("lazy") / "fig8.csv"
    write_raw_recording(path, raw_from_sim(rec))
    return path


def test_calibrate_input_stores_its_record_without_sqlalchemy(
    recording: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'records.sqlite3'}"
    args = ("calibrate", "--input", recording, "--records", url, "--json")
    first, _ = imported_modules(*args)  # no store yet: SQLAlchemy creates it
    assert "sqlalchemy" in first
    assert heavy_among(first, ("scipy", "reportlab")) == set()
    second, out = imported_modules(*args)  # the store exists at this version
    assert heavy_among(second) == set()
    summary = json.loads(out.splitlines()[-1])
    with RecordStore(url) as store:
        stored = store.list(newest_first=False)
    assert len(stored) == 2
    assert [r.verdict for r in stored] == [summary["verdict"]] * 2
    assert stored[1].predicted_heading_error_deg == pytest.approx(
        summary["predicted_heading_error_deg"], abs=1e-6
    )


def test_blas_threads_are_limited_before_numpy_loads(monkeypatch: pytest.MonkeyPatch) -> None:
    """The console script sets one BLAS thread (unless the user chose) while numpy is not yet
    imported: OpenBLAS reads its thread count once, when numpy loads it."""
    from compass_studio import cli

    probe = (
        "import sys\n"
        "from compass_studio import cli\n"
        "cli.build_parser()\n"
        "assert 'numpy' not in sys.modules, 'numpy imported before the BLAS threads are set'\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for name in cli.BLAS_THREADS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "4")  # the user's choice stays
    cli._one_blas_thread()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1" and os.environ["OMP_NUM_THREADS"] == "1"
    assert os.environ["MKL_NUM_THREADS"] == "4"


def test_calibrate_sensor_imports_no_heavy_package(tmp_path: Path) -> None:
    """`calibrate --sensor accel|gyro --input` pays for neither scipy nor reportlab, and the
    job's module loads numpy and the maths only when a calibration runs."""
    rec = simulate("six-face", rate_hz=50.0, duration_s=14.0, seed=2)
    path = tmp_path / "six-face.csv"
    write_raw_recording(path, raw_from_sim(rec))
    url = f"sqlite:///{tmp_path / 'records.sqlite3'}"
    for sensor in ("gyro", "accel"):
        names, out = imported_modules(
            "calibrate", "--sensor", sensor, "--input", path, "--records", url, "--json"
        )
        assert heavy_among(names, ("scipy", "reportlab")) == set(), sensor
        assert json.loads(out.splitlines()[-1])["written"] is False
    probe = (
        "import sys\n"
        "import compass_studio.jobs.calibrate_inertial\n"
        "maths = [m for m in sys.modules if m.startswith('compass_studio.calibration')]\n"
        "assert not maths and 'scipy' not in sys.modules, maths\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
