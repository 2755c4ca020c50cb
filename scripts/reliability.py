"""Compass Studio reliability cases: faults and bad input against the installed console script.

Runs every case (`--only GROUP` for some), checks each against the README's contract (the exit
status; at most one line on stderr, no traceback; no input destroyed; nothing half-written left
behind; the data a stream received kept) and prints a Markdown table for the README's
reliability section: each fault or bad input, how many cases, how many were handled as
documented, what was lost, and the command that reproduces it. Exit status 1 if any case was
not handled as documented.

    .venv/bin/python scripts/reliability.py [--only GROUP ...]

A read-only file system is made with a read-only bind mount (root) or a 0555 directory
(others); a full one with RLIMIT_FSIZE (a write beyond it fails as on a full disk).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def console_script() -> str:
    found = shutil.which("compass-studio", path=str(Path(sys.executable).parent))
    if found is None:
        raise SystemExit("compass-studio is not installed: run bash scripts/bootstrap.sh")
    return found


@dataclass
class Group:
    what: str
    lost: str
    command: str
    cases: int = 0
    ok: int = 0
    failures: list[str] = field(default_factory=list)

    def check(self, name: str, ok: bool, detail: str = "") -> None:
        self.cases += 1
        if ok:
            self.ok += 1
        else:
            self.failures.append(f"{name}: {detail}")


def run(*args: object, preexec: Callable[[], None] | None = None, timeout_s: float = 120.0,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:  # fmt: skip
    return subprocess.run(
        [console_script(), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        preexec_fn=preexec,
        env={**os.environ, "PYTHONWARNINGS": "ignore", **(env or {})},
        check=False,
    )


def one_line(proc: subprocess.CompletedProcess[str], status: int) -> tuple[bool, str]:
    lines = proc.stderr.splitlines()
    ok = proc.returncode == status and len(lines) == 1 and "Traceback" not in proc.stderr
    return ok, f"status {proc.returncode}, stderr {lines[:3]}"


def leftovers(directory: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name not in keep)


@contextlib.contextmanager
def read_only(directory: Path) -> Iterator[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        directory.chmod(0o555)
        try:
            yield directory
        finally:
            directory.chmod(0o755)
        return
    subprocess.run(["mount", "--bind", str(directory), str(directory)], check=True)
    try:
        subprocess.run(["mount", "-o", "remount,bind,ro", str(directory)], check=True)
        yield directory
    finally:
        subprocess.run(["umount", str(directory)], check=True)


def size_limit(limit: int) -> Callable[[], None]:
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


# ---------------------------------------------------------------------------- fixtures


def make_recording(tmp: Path) -> Path:
    from compass_studio.files.recording import RawRecording, write_raw_recording
    from firmware_sim.world.physics import simulate

    rec = simulate("figure-eight", rate_hz=50.0, duration_s=20.0, seed=3, noise_ut=0.35)
    raw = RawRecording(rec.t_s, rec.accel_mps2, rec.gyro_radps, rec.mag_ut)
    path = tmp / "in.csv"
    write_raw_recording(path, raw, metadata={"rate": "50", "filter": "on", "tilt": "accel"})
    return path


# ---------------------------------------------------------------------------- groups


def same_file_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "an output that is an input (same name, relative name, symlink, hard link; the record "
        "store; a calibration file)",
        "nothing",
        "compass-studio replay in.csv --out in.csv",
    )
    d = tmp / "same"
    d.mkdir()
    src = d / "in.csv"
    shutil.copy(rec, src)
    (d / "link.csv").symlink_to(src)
    os.link(src, d / "hard.csv")
    before = src.read_bytes()
    db = d / "r.sqlite3"
    url = f"sqlite:///{db}"
    cal = d / "cal.json"
    run("calibrate", "--input", src, "--out", cal, "--records", url)
    db_before, cal_before = db.read_bytes(), cal.read_bytes()
    for name, args in {
        "replay same name": ["replay", src, "--out", src],
        "replay relative name": ["replay", src, "--out", os.path.relpath(src)],
        "replay symlink": ["replay", src, "--out", d / "link.csv"],
        "replay hard link": ["replay", src, "--out", d / "hard.csv"],
        "replay --out = --calibration": ["replay", src, "--out", cal, "--calibration", cal],
        "calibrate --out = --input": ["calibrate", "--input", src, "--out", src, "--records", url],
        "calibrate --out = the store": ["calibrate", "--input", src, "--out", db, "--records", url],
        "records --csv = the store": ["records", "--records", url, "--csv", db],
    }.items():
        ok, detail = one_line(run(*args), 2)
        intact = src.read_bytes() == before and db.read_bytes() == db_before
        g.check(name, ok and intact and cal.read_bytes() == cal_before, detail)
    return g


ARGUMENTS: dict[str, tuple[list[str], int]] = {
    "no input": (["replay"], 2),
    "unknown option": (["scan", "--sim", "--frobnicate"], 2),
    "bad choice": (["stream", "--sim", "--rate", "10", "--out", "x.csv", "--accel", "g"], 2),
    "--filter maybe": (["stream", "--sim", "--rate", "10", "--out", "x.csv", "--filter", "x"], 2),
    "stream --rate 0": (["stream", "--sim", "--rate", "0", "--out", "x.csv"], 2),
    "stream --rate 201": (["stream", "--sim", "--rate", "201", "--out", "x.csv"], 2),
    "calibrate --rate 0": (["calibrate", "--sim", "--rate", "0"], 2),
    "replay --rate 0": (["replay", "IN", "--out", "x.csv", "--rate", "0"], 2),
    "--link-interval-ms -5": (["scan", "--sim", "--link-interval-ms", "-5"], 2),
    "--link-interval-ms 0.001": (["scan", "--sim", "--link-interval-ms", "0.001"], 2),
    "--link-interval-ms without --sim": (["scan", "--link-interval-ms", "7.5"], 2),
    "--duration 1e300": (
        ["stream", "--sim", "--rate", "10", "--duration", "1e300", "--out", "x.csv"],
        2,
    ),
    "--duration -1": (["stream", "--sim", "--rate", "10", "--duration", "-1", "--out", "x"], 2),
    "--duration inf": (["calibrate", "--sim", "--duration", "inf"], 2),
    "--timeout nan": (["scan", "--sim", "--timeout", "nan"], 2),
    "--hci ''": (["scan", "--hci", ""], 2),
    "--hci unknown scheme": (["scan", "--hci", "bluetooth:0"], 2),
    "--hci port 99999": (["scan", "--hci", "tcp-client:127.0.0.1:99999"], 2),
    "--hci port 0": (["scan", "--hci", "tcp-client:127.0.0.1:0"], 2),
    "--hci no port": (["scan", "--hci", "tcp-client:localhost"], 2),
    "--sim and --hci": (["scan", "--sim", "--hci", "tcp-client:127.0.0.1:1"], 2),
    "--scenario unknown": (["scan", "--sim", "--scenario", "moonwalk"], 2),
    "--scenario without --sim": (["scan", "--scenario", "figure-eight"], 2),
    "--serial twelve": (["records", "--serial", "twelve"], 2),
    "--serial too big": (["records", "--serial", "0x1FFFFFFFF"], 2),
    "--location north": (["calibrate", "--input", "IN", "--location", "north"], 2),
    "--location 91,0": (["calibrate", "--input", "IN", "--location", "91,0"], 2),
    "--records not a url": (["records", "--records", "not a url"], 2),
    "calibrate --input --write": (["calibrate", "--input", "IN", "--write"], 2),
    "--hci usb:0 (absent)": (["scan", "--hci", "usb:0", "--timeout", "1"], 1),
    "--hci nobody listening": (["scan", "--hci", "tcp-client:127.0.0.1:PORT", "--timeout", "1"], 1),
}


def argument_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "bad arguments (argparse errors, rates, link intervals, durations, HCI monikers, "
        "motions, serials, locations, store URLs) and unreachable HCI transports",
        "nothing",
        "compass-studio stream --sim --rate 0 --out x.csv",
    )
    env = {"COMPASS_STUDIO_RECORDS_URL": f"sqlite:///{tmp / 'args.sqlite3'}"}
    port = str(free_port())
    for name, (args, status) in ARGUMENTS.items():
        args = [str(rec) if a == "IN" else a.replace("PORT", port) for a in args]
        ok, detail = one_line(run(*args, env=env), status)
        g.check(name, ok and not Path("x.csv").exists(), detail)
    return g


def output_path_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "an output in a missing directory, on a directory, in a read-only directory, on a full "
        "file system (replay, stream, calibrate, records)",
        "nothing (no output, no temporary file)",
        "compass-studio replay in.csv --out /no/such/dir/out.csv",
    )
    env = {"COMPASS_STUDIO_RECORDS_URL": f"sqlite:///{tmp / 'paths.sqlite3'}"}
    d = tmp / "paths"
    d.mkdir()
    commands = {
        "replay": ["replay", rec, "--out"],
        "stream": ["stream", "--sim", "--rate", "50", "--duration", "2", "--out"],
        "calibrate": ["calibrate", "--input", rec, "--out"],
        "records": ["records", "--csv"],
    }
    for name, args in commands.items():
        ok, detail = one_line(run(*args, d / "none" / "out.csv", env=env), 2)
        g.check(f"{name} missing directory", ok, detail)
        ok, detail = one_line(run(*args, d, env=env), 2)
        g.check(f"{name} on a directory", ok, detail)
        with read_only(d / f"ro-{name}") as ro:
            ok, detail = one_line(run(*args, ro / "out.csv", env=env), 2)
            g.check(f"{name} read-only directory", ok and not any(ro.iterdir()), detail)
    for name in ("replay", "stream", "records"):
        full = d / f"full-{name}"
        full.mkdir()
        if name == "records":
            run("calibrate", "--input", rec, env=env)  # one record to export
        proc = run(*commands[name], full / "out.csv", preexec=size_limit(256), env=env)
        ok, detail = one_line(proc, 1)
        g.check(f"{name} full file system", ok and not any(full.iterdir()), detail)
    return g


def _bad_recordings(rec: Path) -> dict[str, str]:
    text = rec.read_text()
    lines = text.splitlines(keepends=True)
    h = next(i for i, line in enumerate(lines) if line.startswith("t_s,"))
    head, body = "".join(lines[: h + 1]), lines[h + 1 :]

    def with_row(i: int, row: str) -> str:
        return head + "".join(body[:i]) + row + "".join(body[i + 1 :])

    cells = body[10].rstrip("\n").split(",")

    def cell(col: int, value: str) -> str:
        changed = [*cells[:col], value, *cells[col + 1 :]]
        return with_row(10, ",".join(changed) + "\n")

    jump = (
        head
        + "".join(body[:50])
        + "".join(
            f"{float(line.split(',', 1)[0]) + 1e6:.6f},{line.split(',', 1)[1]}"
            for line in body[50:]
        )
    )
    return {
        "empty file": "",
        "only metadata": "# unit: x\n",
        "header only": head,
        "missing column": text.replace(",mz_uT", ",mz", 1),
        "duplicate column": text.replace(",my_uT", ",mx_uT", 1),
        "non-numeric cell": cell(8, "abc"),
        "empty cell": cell(8, ""),
        "NaN": cell(8, "nan"),
        "infinity": cell(1, "inf"),
        "partial gyro": cell(4, ""),
        "short row": with_row(10, "1,2,3\n"),
        "long row": with_row(10, body[10].rstrip("\n") + ",7\n"),
        "time backwards": with_row(10, body[5]),
        "time standing still": with_row(10, body[9]),
        "blank line inside": head + "".join(body[:10]) + "\n" + "".join(body[10:]),
        "not UTF-8": head + "".join(body[:10]) + "\xff\n",
        "# filter: maybe": text.replace("# filter: on", "# filter: maybe"),
        "# tilt: compass": text.replace("# tilt: accel", "# tilt: compass"),
        "a 10^6 s time gap": jump,
    }


def recording_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "bad recordings (cells, columns, rows, time, encoding, metadata a unit would not know, a "
        "10^6 s gap), for replay and calibrate; and what must be read (a UTF-8 BOM, `#` lines "
        "after the header, `# tilt: GYRO`)",
        "nothing (one `FILE:LINE:` line, no output)",
        "compass-studio replay bad.csv --out out.csv",
    )
    d = tmp / "recs"
    d.mkdir()
    db = f"sqlite:///{tmp / 'recs.sqlite3'}"
    for name, text in _bad_recordings(rec).items():
        bad = d / "bad.csv"
        bad.write_bytes(text.encode("utf-8", "surrogateescape").replace(b"\xc3\xbf", b"\xff"))
        out = d / "out.csv"
        ok, detail = one_line(run("replay", bad, "--out", out), 2)
        g.check(f"replay: {name}", ok and not out.exists() and str(bad) in detail, detail)
        if name.startswith("#") or "gap" in name:
            continue  # calibrate does not use filter / tilt / a fixed rate
        ok, detail = one_line(run("calibrate", "--input", bad, "--records", db), 2)
        g.check(f"calibrate: {name}", ok, detail)
    good = rec.read_bytes()
    body = good.split(b"t_s,", 1)
    variants = {
        "UTF-8 BOM": b"\xef\xbb\xbf" + good,
        "# lines after the header": body[0] + b"t_s," + body[1].replace(b"\n", b"\n# gap: x\n", 3),
        "# tilt: GYRO": good.replace(b"# tilt: accel", b"# tilt: GYRO"),
    }
    for name, data in variants.items():
        ok_file = d / "ok.csv"
        ok_file.write_bytes(data)
        proc = run("replay", ok_file, "--out", d / "ok-out.csv")
        g.check(f"read: {name}", proc.returncode == 0 and not proc.stderr, proc.stderr)
    return g


def calibration_file_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "bad calibration files for `replay --calibration` (not JSON, wrong format or version, "
        "model 4 with soft iron, model 7 with off-diagonals, absurd fit error, implausible "
        "coefficients, missing file)",
        "nothing",
        "compass-studio replay in.csv --out out.csv --calibration bad.json",
    )
    d = tmp / "cals"
    d.mkdir()
    cal = d / "cal.json"
    run("calibrate", "--input", rec, "--out", cal, "--records", f"sqlite:///{tmp / 'c.sqlite3'}")
    doc = json.loads(cal.read_text())
    w = [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0 / (1.02 * 0.98 - 0.0001)]]
    mutations: dict[str, dict[str, object] | str] = {
        "not JSON": "{",
        "wrong format": {**doc, "format": "other"},
        "newer version": {**doc, "version": 2},
        "model 4 with soft iron": {**doc, "model": 4, "soft_iron_inverse": w},
        "model 7 with off-diagonals": {**doc, "model": 7, "soft_iron_inverse": w},
        "fit error 1e9 %": {**doc, "fit_error_pct": 1e9},
        "field 150 uT": {**doc, "field_ut": 150.0},
        "offset 5000 uT": {**doc, "offset_ut": [5000.0, 0.0, 0.0]},
        "not symmetric": {**doc, "soft_iron_inverse": [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]},
    }
    for name, mutated in mutations.items():
        bad = d / "bad.json"
        bad.write_text(mutated if isinstance(mutated, str) else json.dumps(mutated))
        out = d / "out.csv"
        ok, detail = one_line(run("replay", rec, "--out", out, "--calibration", bad), 2)
        g.check(name, ok and not out.exists(), detail)
    ok, detail = one_line(run("replay", rec, "--out", d / "o.csv", "--calibration", d / "x"), 2)
    g.check("missing file", ok, detail)
    return g


def store_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "a failed record store (dead PostgreSQL URL, corrupt SQLite file, read-only SQLite "
        "file, a store from a newer release)",
        "the record only (the result printed, the calibration file written; exit 1, one line)",
        "compass-studio calibrate --input in.csv --out cal.json --records "
        "postgresql+psycopg2://u@127.0.0.1:1/db",
    )
    d = tmp / "stores"
    d.mkdir()
    corrupt = d / "corrupt.sqlite3"
    corrupt.write_bytes(b"not a database\n" * 200)
    ro_dir = d / "ro"
    ro_dir.mkdir()
    run("calibrate", "--input", rec, "--records", f"sqlite:///{ro_dir / 'r.sqlite3'}")
    newer = d / "newer.sqlite3"
    run("records", "--records", f"sqlite:///{newer}")
    import sqlite3

    with sqlite3.connect(newer) as conn:
        conn.execute("UPDATE compass_studio_schema SET version = 99")
    urls = {
        "dead PostgreSQL": f"postgresql+psycopg2://u:secret@127.0.0.1:{free_port()}/db",
        "corrupt SQLite": f"sqlite:///{corrupt}",
        "read-only SQLite": f"sqlite:///{ro_dir / 'r.sqlite3'}",
        "newer schema": f"sqlite:///{newer}",
    }
    for name, url in urls.items():
        cal = d / f"{name.replace(' ', '-')}.json"
        with read_only(ro_dir) if name == "read-only SQLite" else contextlib.nullcontext():
            proc = run("calibrate", "--input", rec, "--out", cal, "--records", url, "--json")
        ok, detail = one_line(proc, 1)
        printed = proc.stdout.strip().startswith("{")
        g.check(name, ok and cal.exists() and printed and "secret" not in proc.stderr, detail)
    return g


WRITER = """
import datetime as dt, sys
from compass_studio.files.records import CalibrationRecord, RecordStore
I = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
with RecordStore(sys.argv[1]) as store:
    for i in range(int(sys.argv[2])):
        store.add(CalibrationRecord(serial=i, firmware=None, created=dt.datetime.now(dt.UTC),
            model=4, offset_ut=(0.0, 0.0, 0.0), soft_iron_inverse=I, field_ut=50.0,
            fit_error_pct=1.0, rms_residual_ut=0.1, gaps_pct=1.0, variance_pct=1.0,
            wobble_pct=1.0, sample_count=i, verdict="good"))
"""


def concurrency_cases(tmp: Path, _rec: Path) -> Group:
    g = Group(
        "record writers in several processes at once on one new SQLite store (8 x 50 records)",
        "nothing",
        "8 processes of RecordStore(url).add(...) at once",
    )
    url = f"sqlite:///{tmp / 'shared.sqlite3'}"
    procs = [
        subprocess.Popen([sys.executable, "-c", WRITER, url, "50"], stderr=subprocess.PIPE)
        for _ in range(8)
    ]
    codes = [p.wait(timeout=300) for p in procs]
    from compass_studio.files.records import RecordStore

    with RecordStore(url) as store:
        count = len(store.list())
    for i, code in enumerate(codes):
        g.check(f"writer {i}", code == 0, f"exit {code}")
    g.check("all records stored", count == 400, f"{count} of 400")
    return g


class Serve:
    def __init__(self) -> None:
        self.port = free_port()
        self.process: subprocess.Popen[str] | None = None

    def start(self) -> None:
        for _ in range(50):
            self.process = subprocess.Popen(
                [sys.executable, "-m", "firmware_sim", "serve", "--hci",
                 f"tcp-server:127.0.0.1:{self.port}"],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            )  # fmt: skip
            assert self.process.stdout is not None
            if self.process.stdout.readline().startswith("listening"):
                return
            self.process.wait()
            self.process.stdout.close()
            time.sleep(0.2)
        raise RuntimeError("serve did not start")

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        if self.process is not None and self.process.stdout is not None:
            self.process.stdout.close()


def _wait_for_data(directory: Path, min_bytes: int) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if any(p.stat().st_size >= min_bytes for p in directory.glob(".*.tmp")):
            return
        time.sleep(0.1)
    raise RuntimeError(f"no data in {directory}")


def _stream(*args: object) -> subprocess.Popen[str]:
    return subprocess.Popen([console_script(), "stream", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def link_cases(tmp: Path, _rec: Path) -> Group:
    g = Group(
        "the emulator's controller process killed 3 s into a 16 s stream and restarted 3 s "
        "later; killed for good",
        "the samples of the outage itself (counted in `lost`, a `# gap:` line); nothing that "
        "arrived",
        "kill -9 SERVE_PID during compass-studio stream --hci tcp-client:127.0.0.1:PORT "
        "--rate 50 --duration 16 --out h.csv",
    )
    for restart in (True, False):
        d = tmp / f"link-{restart}"
        d.mkdir()
        serve = Serve()
        serve.start()
        out = d / "h.csv"
        moniker = f"tcp-client:127.0.0.1:{serve.port}"
        proc = _stream("--hci", moniker, "--rate", 50, "--duration", 16, "--out", out, "--json")
        try:
            _wait_for_data(d, 4000)
            serve.kill()
            if restart:
                time.sleep(3.0)
                serve.start()
            stdout, stderr = proc.communicate(timeout=120)
        finally:
            serve.kill()
            if proc.poll() is None:
                proc.kill()
        text = out.read_text() if out.exists() else ""
        gaps = text.count("\n# gap: ")
        if restart:
            summary = json.loads(stdout) if stdout.strip() else {}
            ok = proc.returncode == 0 and gaps == 1 and summary.get("reconnects") == 1
            g.check("controller restarted", ok, f"{proc.returncode} {stdout} {stderr}")
        else:
            ok = proc.returncode == 1 and len(stderr.splitlines()) == 1
            g.check("controller gone", ok and gaps == 1 and text.count("\n") > 40, stderr)
    return g


def signal_cases(tmp: Path, _rec: Path) -> Group:
    g = Group(
        "SIGINT, SIGTERM, SIGHUP during a stream; SIGTERM before the first sample",
        "nothing received is lost (the file ends `# stopped: SIGNAL at t_s=T`); nothing "
        "written when nothing arrived",
        "kill -TERM PID of compass-studio stream --sim --rate 50 --duration 60 --out h.csv",
    )
    for sig, status in ((signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)):
        d = tmp / f"sig-{sig.name}"
        d.mkdir()
        out = d / "h.csv"
        proc = _stream("--sim", "--rate", 50, "--duration", 60, "--out", out, "--json")
        _wait_for_data(d, 3000)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
        received = json.loads(stdout)["received"] if stdout.strip() else -1
        last = out.read_text().splitlines()[-1] if out.exists() else ""
        rows = sum(1 for line in out.read_text().splitlines() if line[:1].isdigit())
        ok = proc.returncode == status and last.startswith(f"# stopped: {sig.name} at t_s=")
        g.check(sig.name, ok and rows == received > 0 and leftovers(d, {"h.csv"}) == [], stderr)
    d = tmp / "sig-early"
    d.mkdir()
    proc = _stream("--sim", "--address", "11:22:33:44:55:66", "--timeout", 30, "--rate", 50,
                   "--out", d / "h.csv")  # fmt: skip
    time.sleep(4.0)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    g.check("SIGTERM before data", proc.returncode == 143 and not any(d.iterdir()), stderr)
    return g


#: The tray commands' bad input (exit 2) and no unit (exit 1): D is a fresh directory, IN the
#: recording (a file where a directory is needed), PORT a closed port.
TRAY_ARGUMENTS: dict[str, tuple[list[str], int]] = {
    "calibrate --units 0": (["calibrate", "--all", "--sim", "--units", "0"], 2),
    "stream --units without --all": (
        ["stream", "--sim", "--units", "2", "--rate", "50", "--out", "D/x.csv"],
        2,
    ),
    "inspect --units without --all": (["inspect", "--sim", "--units", "2"], 2),
    "inspect --units over --hci": (
        ["inspect", "--all", "--units", "2", "--hci", "tcp-client:127.0.0.1:PORT"],
        2,
    ),
    "calibrate --all --address": (
        ["calibrate", "--all", "--sim", "--address", "11:22:33:44:55:66"],
        2,
    ),
    "inspect --all --address": (["inspect", "--all", "--sim", "--address", "11:22:33:44:55:66"], 2),
    "calibrate --batch without --all": (["calibrate", "--sim", "--batch", "b"], 2),
    "inspect --batch without --all": (["inspect", "--sim", "--batch", "b"], 2),
    "calibrate --all --operator blank": (["calibrate", "--all", "--sim", "--operator", " "], 2),
    "inspect --all --calibration FILE": (["inspect", "--all", "--sim", "--calibration", "IN"], 2),
    "stream --all --out missing directory": (
        ["stream", "--all", "--sim", "--rate", "50", "--out", "D/none"],
        2,
    ),
    "stream --all --out a file": (["stream", "--all", "--sim", "--rate", "50", "--out", "IN"], 2),
    "inspect --all --csv a file": (["inspect", "--all", "--sim", "--csv", "IN"], 2),
    "inspect --all --report a file": (["inspect", "--all", "--sim", "--report", "IN"], 2),
    "inspect --all --csv in a missing directory": (
        ["inspect", "--all", "--sim", "--csv", "D/none/csv"],
        2,
    ),
    "inspect --all --csv and --report one directory": (
        ["inspect", "--all", "--sim", "--csv", "D/r", "--report", "D/r"],
        2,
    ),
    "calibrate --all, no unit": (
        ["calibrate", "--all", "--hci", "tcp-client:127.0.0.1:PORT", "--duration", "2"],
        1,
    ),
    "stream --all, no unit": (
        ["stream", "--all", "--hci", "tcp-client:127.0.0.1:PORT", "--rate", "50", "--out", "D"],
        1,
    ),
    "inspect --all, no unit": (
        ["inspect", "--all", "--hci", "tcp-client:127.0.0.1:PORT", "--csv", "D/new"],
        1,
    ),
}


def _tray_argument(arg: str, *, rec: Path, directory: Path, port: str) -> str:
    if arg == "IN":
        return str(rec)
    if arg == "D" or arg.startswith("D/"):
        return str(directory) + arg[1:]
    return arg.replace("PORT", port)


def tray_cases(tmp: Path, rec: Path) -> Group:
    g = Group(
        "the tray commands (`calibrate`, `stream`, `inspect --all`): bad arguments, a file "
        "where a directory is needed, no unit, a read-only or full output directory",
        "nothing (no directory, file or temporary file left; with a full file system every "
        "unit's line is still printed)",
        "compass-studio inspect --all --sim --units 2 --report FULL_DIR --json",
    )
    env = {"COMPASS_STUDIO_RECORDS_URL": f"sqlite:///{tmp / 'tray.sqlite3'}"}
    port = str(free_port())
    for name, (args, status) in TRAY_ARGUMENTS.items():
        d = tmp / "tray" / name.replace(" ", "_")
        d.mkdir(parents=True)
        full = [_tray_argument(a, rec=rec, directory=d, port=port) for a in args]
        ok, detail = one_line(run(*full, "--json", env=env), status)
        g.check(name, ok and leftovers(d, set()) == [], detail)
    sim = ["--all", "--sim", "--units", "2", "--duration", "2", "--json"]
    outputs = {
        "stream": ["stream", "--rate", "50", *sim, "--out"],
        "inspect --csv": ["inspect", *sim, "--csv"],
        "inspect --report": ["inspect", *sim, "--report"],
    }
    for name, args in outputs.items():
        with read_only(tmp / "tray" / f"ro-{name.replace(' ', '_')}") as ro:
            ok, detail = one_line(run(*args, ro), 2)
            g.check(f"{name} read-only directory", ok and not any(ro.iterdir()), detail)
        if name == "inspect --csv":
            continue  # a clean unit's segments CSV is its header: it fits in any limit
        full_dir = tmp / "tray" / f"full-{name.replace(' ', '_')}"
        full_dir.mkdir()
        proc = run(*args, full_dir, preexec=size_limit(256))
        ok, detail = one_line(proc, 1)
        lines = [json.loads(line) for line in proc.stdout.splitlines()]
        every_unit = len(lines) == 3 and "batch" not in lines[0] and "units" in lines[-1]
        g.check(f"{name} full file system", ok and every_unit and leftovers(full_dir, set()) == [],
                f"{detail}, {len(lines)} lines, left {leftovers(full_dir, set())}")  # fmt: skip
    return g


GROUPS: dict[str, Callable[[Path, Path], Group]] = {
    "same-file": same_file_cases,
    "arguments": argument_cases,
    "paths": output_path_cases,
    "recordings": recording_cases,
    "calibration-files": calibration_file_cases,
    "stores": store_cases,
    "concurrency": concurrency_cases,
    "link": link_cases,
    "signals": signal_cases,
    "tray": tray_cases,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", choices=sorted(GROUPS), default=None)
    args = parser.parse_args()
    groups: list[Group] = []
    with tempfile.TemporaryDirectory(prefix="compass-reliability-") as tmp_name:
        tmp = Path(tmp_name)
        os.chdir(tmp)
        rec = make_recording(tmp)
        for name in args.only or list(GROUPS):
            print(f"running {name} ...", file=sys.stderr, flush=True)
            groups.append(GROUPS[name](tmp, rec))
    print("| fault or bad input | cases | handled as documented | lost | reproduce |")
    print("|---|---|---|---|---|")
    for g in groups:
        print(f"| {g.what} | {g.cases} | {g.ok} | {g.lost} | `{g.command}` |")
    total, ok = sum(g.cases for g in groups), sum(g.ok for g in groups)
    print(f"\n{ok} of {total} cases handled as documented, by `python scripts/reliability.py`.")
    for g in groups:
        for failure in g.failures:
            print(f"NOT HANDLED: {failure}", file=sys.stderr)
    return 0 if ok == total else 1


if __name__ == "__main__":
    raise SystemExit(main())
