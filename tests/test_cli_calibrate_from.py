"""`compass-studio calibrate --from CAL.json --write`: a saved calibration written to a unit,
through the installed console script."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from compass_studio.files import calfile
from compass_studio.files.recording import write_raw_recording
from firmware_sim.world.physics import simulate
from tests.support.cli import raw_from_sim, run_cli
from tests.test_cli_calibrate import JSON_KEYS

EMULATED_SERIAL = 0x0A11


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A calibration file of the emulated unit (from a recording of its figure-eight)."""
    folder = tmp_path_factory.mktemp("from")
    rec = raw_from_sim(simulate("figure-eight", rate_hz=50.0, duration_s=30.0, seed=5))
    src = folder / "fig8.csv"
    write_raw_recording(src, rec, metadata={**rec.metadata, "serial": f"0x{EMULATED_SERIAL:08X}"})
    out = folder / "cal.json"
    proc, _ = run_cli(
        "calibrate", "--input", src, "--out", out, "--records", f"sqlite:///{folder / 'r.db'}"
    )
    assert proc.returncode == 0, proc.stderr
    assert calfile.load(out).serial == EMULATED_SERIAL
    return out


def test_saved_calibration_is_written_and_confirmed(saved: Path) -> None:
    proc, _ = run_cli("calibrate", "--from", saved, "--write", "--sim", "--json")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    result = json.loads(lines[-1])
    assert set(result) == JSON_KEYS
    assert result["written"] is True
    cal = calfile.load(saved)
    assert result["model"] == int(cal.model)
    assert result["hard_iron_uT"] == pytest.approx(list(cal.offset_ut), abs=1e-6)
    assert result["verdict"] == cal.quality["verdict"]
    assert proc.stderr.strip() == ""


def test_human_output_lists_every_step(saved: Path) -> None:
    proc, _ = run_cli("calibrate", "--from", saved, "--write", "--sim")
    assert proc.returncode == 0, proc.stderr
    for step in ("write", "read_back", "compare", "commit", "status"):
        assert f"write-back      {step}: ok" in proc.stdout
    assert "written         yes" in proc.stdout


def test_another_units_calibration_is_not_written(saved: Path, tmp_path: Path) -> None:
    doc = json.loads(saved.read_text())
    doc["unit"]["serial"] = 0x1234
    other = tmp_path / "other.json"
    other.write_text(json.dumps(doc))
    proc, _ = run_cli("calibrate", "--from", other, "--write", "--sim", "--json")
    assert proc.returncode == 1
    assert json.loads(proc.stdout.strip().splitlines()[-1])["written"] is False
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "0x00001234" in lines[0] and "not written" in lines[0], lines


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("{not json", "not JSON"),
        ('{"format": "compass-studio-calibration", "version": 9}', "newer Compass Studio"),
    ],
)
def test_a_bad_file_is_bad_input(tmp_path: Path, text: str, problem: str) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    proc, _ = run_cli("calibrate", "--from", bad, "--write", "--sim", "--json")
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and problem in lines[0] and "bad.json" in lines[0], lines


@pytest.mark.parametrize(
    ("extra", "problem"),
    [
        (("--sim",), "needs --write"),
        (("--write", "--input", "x.csv"), "not --input"),
        (("--write", "--sim", "--out", "y.json"), "no --out"),
    ],
)
def test_from_needs_write_and_a_unit(saved: Path, extra: tuple[str, ...], problem: str) -> None:
    proc, _ = run_cli("calibrate", "--from", saved, *extra)
    assert proc.returncode == 2
    assert problem in proc.stderr


def test_missing_file_is_bad_input(tmp_path: Path) -> None:
    proc, _ = run_cli("calibrate", "--from", tmp_path / "none.json", "--write", "--sim")
    assert proc.returncode == 2
    assert "file not found" in proc.stderr


def test_written_file_survives_and_inspect_auto_uses_it(saved: Path, tmp_path: Path) -> None:
    """Over a real HCI socket to `serve` with an NVM folder: the saved calibration written
    with --from is what the unit stores, and `inspect --calibration auto` reads it back."""
    port = _free_port()
    serve = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "serve",
            "--hci",
            f"tcp-server:127.0.0.1:{port}",
            "--scenario",
            "figure-eight",
            "--nvm-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert serve.stdout is not None
        assert serve.stdout.readline().startswith("listening on")
        moniker = f"tcp-client:127.0.0.1:{port}"
        proc, _ = run_cli("calibrate", "--from", saved, "--write", "--hci", moniker, "--json")
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout.strip().splitlines()[-1])["written"] is True
        assert list(tmp_path.glob("unit-*.nvm"))
        proc, _ = run_cli("inspect", "--hci", moniker, "--duration", "4", "--json")
        assert proc.returncode == 0, proc.stderr
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        cal = calfile.load(saved)
        assert result["calibration"].startswith("the unit's stored calibration")
        assert result["baseline_field_uT"] == pytest.approx(cal.field_ut, abs=1e-3)
    finally:
        serve.terminate()
        serve.wait(timeout=10)
        if serve.stdout is not None:
            serve.stdout.close()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_every_write_back_is_on_record_and_a_refused_file_is_not(
    saved: Path, tmp_path: Path
) -> None:
    from compass_studio.files.records import RecordStore

    url = f"sqlite:///{tmp_path / 'line.db'}"
    proc, _ = run_cli("calibrate", "--from", saved, "--write", "--sim", "--records", url)
    assert proc.returncode == 0, proc.stderr
    cal = calfile.load(saved)
    with RecordStore(url) as store:
        (record,) = store.list()
    assert f"record          #{record.id}" in proc.stdout
    assert record.written is True and record.serial == EMULATED_SERIAL
    assert record.offset_ut == pytest.approx(cal.offset_ut)
    assert record.verdict == cal.quality["verdict"] and record.model == int(cal.model)
    assert record.predicted_heading_error_deg == cal.quality["predicted_heading_error_deg"]
    assert str(saved) in (record.source or "")
    doc = json.loads(saved.read_text())
    doc["unit"]["serial"] = 0x1234
    other = tmp_path / "other.json"
    other.write_text(json.dumps(doc))
    proc, _ = run_cli("calibrate", "--from", other, "--write", "--sim", "--records", url)
    assert proc.returncode == 1
    with RecordStore(url) as store:
        assert len(store.list()) == 1  # nothing was written to the unit: nothing to record


def test_an_unusable_store_stops_before_the_unit_is_touched(saved: Path) -> None:
    dead = "postgresql+psycopg2://nobody@127.0.0.1:1/none"
    proc, _ = run_cli("calibrate", "--from", saved, "--write", "--sim", "--records", dead)
    assert proc.returncode == 1
    assert "write-back" not in proc.stdout  # no step ran
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    proc, _ = run_cli("calibrate", "--from", saved, "--write", "--sim", "--records", "nonsense")
    assert proc.returncode == 2, proc.stderr
