"""Bad input to every command, through the installed console script: each is ONE line on stderr
with the documented exit status (2 bad input, 1 the job could not be done), no traceback, and
no input ever destroyed by an output."""

from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest

from compass_studio.files.recording import read_heading_csv, write_raw_recording
from firmware_sim.world.physics import simulate
from tests.support.cli import raw_from_sim, run_cli
from tests.support.fs import file_size_limit, read_only_dir


def _one_line(proc: subprocess.CompletedProcess[str], status: int, *needles: str) -> str:
    lines = proc.stderr.splitlines()
    assert proc.returncode == status, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("compass-studio: error: "), lines[0]
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = raw_from_sim(simulate("figure-eight", rate_hz=50.0, duration_s=6.0, seed=3))
    path = tmp_path_factory.mktemp("rec") / "in.csv"
    write_raw_recording(path, rec, metadata={"rate": "50", "filter": "on", "tilt": "accel"})
    return path


def _copy(src: Path, dst: Path) -> Path:
    dst.write_bytes(src.read_bytes())
    return dst


# ---------------------------------------------------------------------------- output = input


@pytest.mark.parametrize("how", ["same name", "relative name", "symlink", "hard link"])
def test_replay_never_overwrites_its_input(recording: Path, tmp_path: Path, how: str) -> None:
    src = _copy(recording, tmp_path / "in.csv")
    before = src.read_bytes()
    out = {"same name": src, "relative name": Path(os.path.relpath(src))}.get(how)
    if how == "symlink":
        out = tmp_path / "link.csv"
        out.symlink_to(src)
    elif how == "hard link":
        out = tmp_path / "hard.csv"
        os.link(src, out)
    assert out is not None
    _one_line(run_cli("replay", src, "--out", out)[0], 2, "it would be overwritten")
    assert src.read_bytes() == before


def test_calibrate_never_overwrites_its_input_or_the_record_store(
    recording: Path, tmp_path: Path
) -> None:
    src = _copy(recording, tmp_path / "in.csv")
    before = src.read_bytes()
    db = tmp_path / "records.sqlite3"
    records = f"sqlite:///{db}"
    proc, _ = run_cli("calibrate", "--input", src, "--out", src, "--records", records)
    _one_line(proc, 2, "is the input", "it would be overwritten")
    assert src.read_bytes() == before
    # the record store's file is an input too
    proc, _ = run_cli("calibrate", "--input", src, "--records", records)
    assert proc.returncode == 0, proc.stderr
    db_before = db.read_bytes()
    proc, _ = run_cli("calibrate", "--input", src, "--out", db, "--records", records)
    _one_line(proc, 2, "is the record store")
    proc, _ = run_cli("records", "--records", records, "--csv", db)
    _one_line(proc, 2, "is the record store")
    assert db.read_bytes() == db_before


def test_replay_never_overwrites_its_calibration_file(recording: Path, tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'r.sqlite3'}"
    cal = tmp_path / "cal.json"
    proc, _ = run_cli("calibrate", "--input", recording, "--out", cal, "--records", db)
    assert proc.returncode == 0, proc.stderr
    before = cal.read_bytes()
    _one_line(run_cli("replay", recording, "--out", cal, "--calibration", cal)[0], 2, "calibration")
    assert cal.read_bytes() == before


# ---------------------------------------------------------------------------- arguments


ARGUMENT_ERRORS = {
    "argparse: no command arguments": (["replay"], 2, "required"),
    "argparse: unknown option": (["scan", "--sim", "--frobnicate"], 2, "unrecognized"),
    "argparse: bad choice": (
        ["stream", "--sim", "--rate", "10", "--out", "x.csv", "--accel", "g"],
        2,
        "invalid choice",
    ),
    "stream --rate 0": (["stream", "--sim", "--rate", "0", "--out", "x.csv"], 2, "1-200 Hz"),
    "calibrate --rate 0": (["calibrate", "--sim", "--rate", "0"], 2, "1-200 Hz"),
    "stream --refresh 11": (
        ["stream", "--sim", "--rate", "10", "--refresh", "11", "--out", "x.csv"],
        2,
        "0-10 Hz",
    ),
    "--link-interval-ms -5": (
        ["stream", "--sim", "--link-interval-ms", "-5", "--rate", "10", "--out", "x.csv"],
        2,
        "BLE connection interval",
    ),
    "--link-interval-ms 0.001": (
        ["stream", "--sim", "--link-interval-ms", "0.001", "--rate", "10", "--out", "x.csv"],
        2,
        "BLE connection interval",
    ),
    "--duration 1e300": (
        ["stream", "--sim", "--rate", "10", "--duration", "1e300", "--out", "x.csv"],
        2,
        "at most a week",
    ),
    "--duration nan": (
        ["stream", "--sim", "--rate", "10", "--duration", "nan", "--out", "x.csv"],
        2,
        "positive number",
    ),
    "--timeout -1": (["scan", "--sim", "--timeout", "-1"], 2, "positive number"),
    "--hci empty": (["scan", "--hci", ""], 2, "empty transport moniker"),
    "--hci unknown scheme": (["scan", "--hci", "bluetooth:0"], 2, "unknown transport"),
    "--hci port too big": (["scan", "--hci", "tcp-client:127.0.0.1:99999"], 2, "PORT 1-65535"),
    "--hci port zero": (["scan", "--hci", "tcp-client:127.0.0.1:0"], 2, "PORT 1-65535"),
    "--hci no port": (["scan", "--hci", "tcp-client:127.0.0.1"], 2, "HOST:PORT"),
    "--scenario unknown": (["scan", "--sim", "--scenario", "moonwalk"], 2, "unknown motion"),
    "--scenario without --sim": (["scan", "--scenario", "figure-eight"], 2, "needs --sim"),
    "studio --accel-errors without --sim": (["--accel-errors"], 2, "--accel-errors needs --sim"),
    "--serial": (["records", "--serial", "twelve"], 2, "not a serial number"),
    "--location": (["calibrate", "--input", "x.csv", "--location", "north"], 2, "LAT,LON"),
}


@pytest.mark.parametrize("name", sorted(ARGUMENT_ERRORS))
def test_bad_arguments_are_one_line(name: str, tmp_path: Path) -> None:
    args, status, needle = ARGUMENT_ERRORS[name]
    proc, _ = run_cli(*args, env={"COMPASS_STUDIO_RECORDS_URL": f"sqlite:///{tmp_path}/r.db"})
    _one_line(proc, status, needle)
    assert not (Path.cwd() / "x.csv").exists()


def test_valid_but_unreachable_hci_is_one_line_exit_1(tmp_path: Path) -> None:
    out = tmp_path / "x.csv"
    # a USB controller that is not there: whatever the driver raises is one line, status 1
    proc, _ = run_cli("stream", "--hci", "usb:0", "--rate", "10", "--out", out, timeout_s=60)
    _one_line(proc, 1, "usb:0")
    assert not out.exists()


# ---------------------------------------------------------------------------- output paths


def test_output_paths_that_cannot_be_written(recording: Path, tmp_path: Path) -> None:
    missing = tmp_path / "no-such-dir" / "out.csv"
    for args in (
        ["replay", recording, "--out", missing],
        ["stream", "--sim", "--rate", "10", "--out", missing],
        ["calibrate", "--input", recording, "--out", missing],
        ["records", "--csv", missing],
    ):
        env = {"COMPASS_STUDIO_RECORDS_URL": f"sqlite:///{tmp_path}/r.db"}
        _one_line(run_cli(*args, env=env)[0], 2, "does not exist")
        _one_line(run_cli(*args[:-1], tmp_path, env=env)[0], 2, "is a directory")
    assert not missing.parent.exists()
    with read_only_dir(tmp_path / "ro") as ro:
        proc, _ = run_cli("replay", recording, "--out", ro / "out.csv")
        _one_line(proc, 2, "not writable")
        assert list(ro.iterdir()) == []


def test_a_full_file_system_is_one_line_exit_1_and_leaves_nothing(
    recording: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out.csv"
    proc, _ = run_cli("replay", recording, "--out", out, preexec_fn=file_size_limit(4096))
    _one_line(proc, 1, f"cannot write {out}", "File too large")
    assert list(tmp_path.iterdir()) == []
    args = ("stream", "--sim", "--rate", "50", "--duration", "3", "--out", out)
    proc, _ = run_cli(*args, preexec_fn=file_size_limit(2048))
    _one_line(proc, 1, f"cannot write {out}", "File too large")
    assert list(tmp_path.iterdir()) == []


def test_outputs_follow_the_umask(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    for mask, mode in ((0o022, 0o644), (0o002, 0o664)):

        def set_mask(mask: int = mask) -> None:
            os.umask(mask)

        proc, _ = run_cli("replay", recording, "--out", out, preexec_fn=set_mask)
        assert proc.returncode == 0, proc.stderr
        assert stat.S_IMODE(out.stat().st_mode) == mode


# ---------------------------------------------------------------------------- recordings


@pytest.mark.parametrize(
    ("key", "value"), [("filter", "maybe"), ("tilt", "compass"), ("filter", "2")]
)
def test_metadata_a_unit_would_not_know_is_refused(
    recording: Path, tmp_path: Path, key: str, value: str
) -> None:
    src = tmp_path / "in.csv"
    lines = recording.read_text().splitlines(keepends=True)
    number = next(i for i, line in enumerate(lines) if line.startswith(f"# {key}:"))
    lines[number] = f"# {key}: {value}\n"
    src.write_text("".join(lines))
    out = tmp_path / "out.csv"
    _one_line(run_cli("replay", src, "--out", out)[0], 2, f"{src}:{number + 1}:", value)
    assert not out.exists()


def test_metadata_in_capitals_means_what_it_says(recording: Path, tmp_path: Path) -> None:
    src = tmp_path / "in.csv"
    src.write_text(recording.read_text().replace("# tilt: accel", "# tilt: GYRO"))
    proc, _ = run_cli("replay", src, "--out", tmp_path / "out.csv")
    assert proc.returncode == 0, proc.stderr
    assert read_heading_csv(tmp_path / "out.csv").metadata["tilt"] == "gyro"


def test_a_huge_time_gap_is_refused_by_replay(recording: Path, tmp_path: Path) -> None:
    lines = recording.read_text().splitlines(keepends=True)
    header = next(i for i, line in enumerate(lines) if line.startswith("t_s,"))
    cut = header + 100
    shifted = []
    for line in lines[cut:]:
        t, rest = line.split(",", 1)
        shifted.append(f"{float(t) + 1e6:.6f},{rest}")
    src = tmp_path / "gap.csv"
    src.write_text("".join(lines[:cut] + shifted))
    out = tmp_path / "out.csv"
    _one_line(run_cli("replay", src, "--out", out)[0], 2, f"{src}:{cut + 1}:", "time jumps")
    assert not out.exists()


def test_a_utf8_bom_is_read(recording: Path, tmp_path: Path) -> None:
    src = tmp_path / "bom.csv"
    src.write_bytes(b"\xef\xbb\xbf" + recording.read_bytes())
    proc, _ = run_cli("replay", src, "--out", tmp_path / "out.csv")
    assert proc.returncode == 0, proc.stderr
    plain = tmp_path / "plain.csv"
    assert run_cli("replay", recording, "--out", plain)[0].returncode == 0
    a, b = read_heading_csv(tmp_path / "out.csv"), read_heading_csv(plain)
    np.testing.assert_array_equal(a.heading_deg, b.heading_deg)
