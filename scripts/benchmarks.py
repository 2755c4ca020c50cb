"""Compass Studio benchmarks: measure the product's speed and accuracy targets and print a table.

Run with `bash scripts/bench.sh` (set-up included) or `.venv/bin/python scripts/benchmarks.py`.
Every figure is measured on this run, through the installed `compass-studio` console script or
the emulator, never copied; the table is Markdown so it can be pasted into the README.
Benchmarks print figures and do not fail on a slow machine: the targets are stated beside them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from compass_studio.calibration import LiveCalibrator, expected_field
from compass_studio.calibration.groundtruth import calibration_error
from compass_studio.files import calfile
from compass_studio.files.recording import RawRecording, read_heading_csv, write_raw_recording
from firmware_sim.world.physics import simulate
from protocol import MAG_UT_PER_COUNT

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Row:
    what: str
    figure: str
    target: str
    command: str


def console_script() -> str:
    found = shutil.which("compass-studio", path=str(Path(sys.executable).parent))
    if found is None:
        raise SystemExit("compass-studio is not installed: run bash scripts/bootstrap.sh")
    return found


def run(
    args: list[str], timeout_s: float = 600.0
) -> tuple[subprocess.CompletedProcess[str], float]:
    start = time.perf_counter()
    proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return proc, time.perf_counter() - start


def child_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def raw_recording(scenario: str, rate_hz: float, duration_s: float, seed: int) -> RawRecording:
    rec = simulate(scenario, rate_hz=rate_hz, duration_s=duration_s, seed=seed, noise_ut=0.35)
    return RawRecording(
        t_s=rec.t_s,
        accel_mps2=rec.accel_mps2,
        gyro_radps=rec.gyro_radps,
        mag_ut=rec.mag_ut,
        metadata={"unit": "simulated", "rate": f"{rate_hz:g}", "source": scenario},
    )


def bench_replay(tmp: Path) -> list[Row]:
    src = tmp / "replay-in.csv"
    write_raw_recording(src, raw_recording("wrist-walk", 100.0, 600.0, seed=1))
    out = tmp / "replay-out.csv"
    cmd = [console_script(), "replay", str(src), "--out", str(out), "--tilt", "gyro"]
    _, wall_s = run(cmd)
    rows = len(read_heading_csv(out).t_s)
    return [
        Row(
            "replay, 10 min at 100 Hz (60,000 samples), whole command",
            f"{wall_s:.2f} s ({rows} rows)",
            "< 10 s",
            "compass-studio replay IN.csv --out OUT.csv --tilt gyro",
        )
    ]


def _write_big_recording(path: Path, size_bytes: int, rate_hz: float = 200.0) -> int:
    """A raw recording of about `size_bytes` at `rate_hz`: 10 minutes of wrist-walk repeated
    (its cells reformatted once, t_s continued); the number of rows."""
    block = path.with_name("block.csv")
    write_raw_recording(block, raw_recording("wrist-walk", rate_hz, 600.0, seed=2))
    lines = block.read_text().splitlines(keepends=True)
    header_at = next(i for i, line in enumerate(lines) if line.startswith("t_s,"))
    head, body = lines[: header_at + 1], lines[header_at + 1 :]
    rests = [line.split(",", 1)[1] for line in body]
    block.unlink()
    rows = 0
    with path.open("w", encoding="utf-8") as handle:
        handle.writelines(head)
        written = sum(len(line) for line in head)
        while written < size_bytes:
            text = "".join([f"{(rows + i) / rate_hz:.6f},{rest}" for i, rest in enumerate(rests)])
            handle.write(text)
            written += len(text)
            rows += len(rests)
    return rows


def _time_v(cmd: list[str]) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak RSS (MB) of the whole command, by
    `/usr/bin/time -v`."""
    start = time.perf_counter()
    proc = subprocess.run(
        ["/usr/bin/time", "-v", *cmd], capture_output=True, text=True, check=False
    )
    wall_s = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    match = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    rss_mb = int(match.group(1)) / 1024 if match else math.nan
    cpu_s = sum(
        float(m) for m in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)", proc.stderr)
    )
    return wall_s, cpu_s, rss_mb


def bench_replay_1gb(tmp: Path, size_gb: float) -> list[Row]:
    """Replay of a 1 GB recording at 200 Hz: throughput (rows of the whole command per wall
    second) and peak RSS; calibrate's peak RSS on the same file would take hours of refits, so
    it is measured on the first 5 % of it."""
    src = tmp / "big.csv"
    rows = _write_big_recording(src, int(size_gb * 1e9))
    size_mb = src.stat().st_size / 1e6
    out = tmp / "big-out.csv"
    cmd = [console_script(), "replay", str(src), "--out", str(out), "--tilt", "gyro"]
    wall_s, cpu_s, rss_mb = _time_v(cmd)
    out.unlink()
    part = tmp / "part.csv"
    with src.open() as full, part.open("w") as cut:
        for i, line in enumerate(full):
            cut.write(line)
            if i > rows // 20:
                break
    cal_cmd = [console_script(), "calibrate", "--input", str(part), "--records",
               f"sqlite:///{tmp / 'r.sqlite3'}", "--json"]  # fmt: skip
    cal_wall_s, _cal_cpu_s, cal_rss_mb = _time_v(cal_cmd)
    part_mb = part.stat().st_size / 1e6
    src.unlink()
    return [
        Row(
            f"replay, {size_mb:,.0f} MB recording at 200 Hz ({rows:,} rows), whole command",
            f"{rows / wall_s:,.0f} rows/s ({wall_s:.0f} s wall; {rows / cpu_s:,.0f} rows per "
            f"CPU second), peak RSS {rss_mb:.0f} MB",
            ">= 200,000 rows/s, < 300 MB",
            "/usr/bin/time -v compass-studio replay BIG.csv --out OUT.csv --tilt gyro",
        ),
        Row(
            f"calibrate, {part_mb:,.0f} MB of that recording, whole command",
            f"peak RSS {cal_rss_mb:.0f} MB ({cal_wall_s:.0f} s)",
            "< 300 MB",
            "/usr/bin/time -v compass-studio calibrate --input PART.csv --json",
        ),
    ]


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a running process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stream_rows(label: str, summary: dict[str, Any], cpu_pct: str, command: str) -> list[Row]:
    return [
        Row(
            f"{label}: received / lost",
            f"{summary['received']} / {summary['lost']} at {summary['rate_hz']:.1f} Hz",
            "lost = 0",
            command,
        ),
        Row(
            f"{label}: latency median / p99",
            f"{_ms(summary['latency_ms_p50'])} / {_ms(summary['latency_ms_p99'])} ms",
            "measurable where the emulator runs in-process",
            command,
        ),
        Row(f"{label}: CPU", cpu_pct, "< 15 % of one core at 200 Hz", command),
    ]


def bench_stream_in_process(tmp: Path, duration_s: float) -> list[Row]:
    args = ["--sim", "--scenario", "wrist-walk", "--link-interval-ms", "7.5", "--rate", "200"]
    cmd = [console_script(), "stream", *args, "--filter", "on", "--duration", f"{duration_s:g}"]
    cmd += ["--out", str(tmp / "stream.csv"), "--json"]
    cpu0 = child_cpu_s()
    proc, wall_s = run(cmd)
    cpu_pct = 100.0 * (child_cpu_s() - cpu0) / wall_s
    summary = json.loads(proc.stdout)
    shown = f"stream --sim {' '.join(args[1:])} --filter on --duration {duration_s:g} --json"
    return _stream_rows(
        f"stream 200 Hz, {duration_s:g} s wrist-walk, timed link 7.5 ms, in-process",
        summary,
        f"{cpu_pct:.1f} % of one core (app + unit, whole process incl. start-up)",
        shown,
    )


def bench_stream_tcp(tmp: Path, duration_s: float) -> list[Row]:
    serve = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "serve",
            "--hci",
            "tcp-server:127.0.0.1:0",
            "--scenario",
            "wrist-walk",
            "--interval-ms",
            "7.5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert serve.stdout is not None
        line = serve.stdout.readline()
        match = re.search(r"tcp-server:([\d.]+):(\d+)", line)
        if match is None:
            raise SystemExit(f"serve printed no port: {line!r}")
        moniker = f"tcp-client:{match.group(1)}:{match.group(2)}"
        cmd = [console_script(), "stream", "--hci", moniker, "--rate", "200", "--filter", "on"]
        cmd += ["--duration", f"{duration_s:g}", "--out", str(tmp / "tcp.csv"), "--json"]
        cpu0, serve_cpu0 = child_cpu_s(), process_cpu_s(serve.pid)
        proc, wall_s = run(cmd)
        client_pct = 100.0 * (child_cpu_s() - cpu0) / wall_s
        serve_pct = 100.0 * (process_cpu_s(serve.pid) - serve_cpu0) / wall_s
    finally:
        serve.terminate()
        serve.wait(timeout=30)
    summary = json.loads(proc.stdout)
    return _stream_rows(
        f"stream 200 Hz, {duration_s:g} s, to `python -m firmware_sim serve` over TCP HCI",
        summary,
        f"client {client_pct:.1f} %, serve {serve_pct:.1f} % of one core",
        "stream --hci tcp-client:127.0.0.1:PORT --rate 200 --filter on --json",
    )


def _serve(units: int, interval_ms: float = 7.5) -> tuple[subprocess.Popen[str], str]:
    """`python -m firmware_sim serve` with `units` units; (the process, its tcp-client moniker)."""
    serve = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "serve", "--hci", "tcp-server:127.0.0.1:0",
         "--scenario", "figure-eight", "--units", str(units), "--interval-ms", f"{interval_ms:g}"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    assert serve.stdout is not None
    line = serve.stdout.readline()
    match = re.search(r"tcp-server:([\d.]+):(\d+)", line)
    if match is None:
        serve.terminate()
        raise SystemExit(f"serve printed no port: {line!r}")
    return serve, f"tcp-client:{match.group(1)}:{match.group(2)}"


def _stream_all(
    link: list[str], out: Path, duration_s: float
) -> tuple[list[dict[str, Any]], dict[str, Any], float]:
    """`stream --all` raw at 50 Hz: (unit lines, tray line, CPU % of one core of that process:
    utime + stime from /proc over its whole life, start-up and connections included)."""
    out.mkdir()
    cmd = [console_script(), "stream", "--all", *link, "--rate", "50", "--mode", "raw"]
    cmd += ["--duration", f"{duration_s:g}", "--out", str(out), "--json"]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cpu_s = 0.0
    while proc.poll() is None:  # the last reading before it exits
        try:
            cpu_s = process_cpu_s(proc.pid)
        except (OSError, IndexError, ValueError):
            break
        time.sleep(0.2)
    stdout, stderr = proc.communicate(timeout=600)
    wall_s = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{stderr}")
    *units, tray = [json.loads(line) for line in stdout.splitlines()]
    return units, tray, 100.0 * cpu_s / wall_s


def _tray_figure(units: list[dict[str, Any]], tray: dict[str, Any]) -> str:
    p99 = [u["latency_ms_p99"] for u in units if u.get("latency_ms_p99") is not None]
    latency = f", latency p99 worst unit {max(p99):.1f} ms" if p99 else ", latency n/a"
    load = f", load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    return (
        f"received {tray['received']}, lost {tray['lost']}, failed {tray['failed']}{latency}{load}"
    )


def bench_tray(tmp: Path, duration_s: float) -> list[Row]:
    """K = 1, 4, 8 units streaming raw at 50 Hz at once through one controller at 7.5 ms with
    the default packets per event; then the most units at 50 Hz with zero loss."""
    rows: list[Row] = []
    target = "8 units: lost = 0, CPU < 60 % of one core"
    for k in (1, 4, 8):
        link = ["--sim", "--units", str(k), "--link-interval-ms", "7.5"]
        units, tray, cpu_pct = _stream_all(link, tmp / f"tray-sim-{k}", duration_s)
        rows.append(Row(
            f"stream --all, {k} unit(s) raw 50 Hz, {duration_s:g} s, one controller 7.5 ms, "
            "in-process (units in the same process)",
            f"{_tray_figure(units, tray)}; CPU {cpu_pct:.1f} % of one core (app + {k} units)",
            target, f"stream --all --sim --units {k} --link-interval-ms 7.5 --rate 50 "
            f"--mode raw --duration {duration_s:g} --out DIR --json",
        ))  # fmt: skip
        serve, moniker = _serve(k)
        try:
            serve_cpu0, t0 = process_cpu_s(serve.pid), time.perf_counter()
            units, tray, cpu_pct = _stream_all(
                ["--hci", moniker], tmp / f"tray-hci-{k}", duration_s
            )
            serve_pct = 100.0 * (process_cpu_s(serve.pid) - serve_cpu0) / (time.perf_counter() - t0)
        finally:
            serve.terminate()
            serve.wait(timeout=30)
        rows.append(Row(
            f"stream --all, {k} unit(s) raw 50 Hz, {duration_s:g} s, one controller 7.5 ms, "
            "to `serve --units K` over TCP HCI",
            f"{_tray_figure(units, tray)}; CPU of stream --all {cpu_pct:.1f} % of one core "
            f"(serve {serve_pct:.1f} %)",
            target, f"stream --all --hci tcp-client:127.0.0.1:PORT --rate 50 --mode raw "
            f"--duration {duration_s:g} --out DIR --json",
        ))  # fmt: skip
    rows.append(_most_units_without_loss(tmp, duration_s))
    return rows


def _tray_run(tmp: Path, k: int, duration_s: float) -> tuple[dict[str, Any], float, bool]:
    """K units in-process (as the 8-unit row): (tray line, CPU %, zero loss and all found)."""
    link = ["--sim", "--units", str(k), "--link-interval-ms", "7.5"]
    units, tray, cpu_pct = _stream_all(link, tmp / f"most-{k}", duration_s)
    print(f"  K={k}: {_tray_figure(units, tray)}, CPU {cpu_pct:.1f} %", file=sys.stderr)
    return tray, cpu_pct, not tray["lost"] and not tray["failed"] and tray["units"] == k


def _most_units_without_loss(tmp: Path, duration_s: float) -> Row:
    """Up from 8 units in steps of 4 until a stream loses samples or a unit fails (down to 1
    if 8 already does); the largest K without loss, and what the first lossy K did."""
    best, detail, lossy = 0, "", ""
    steps = list(range(8, 33, 4))
    for k in steps:
        tray, cpu_pct, clean = _tray_run(tmp, k, duration_s)
        if not clean:
            lossy = f"; K = {k}: lost {tray['lost']}, failed {tray['failed']}, CPU {cpu_pct:.1f} %"
            break
        best, detail = k, f" (CPU {cpu_pct:.1f} % of one core, app + units)"
    if best == 0:
        for k in (6, 4, 2, 1):
            tray, cpu_pct, clean = _tray_run(tmp, k, duration_s)
            if clean:
                best, detail = k, f" (CPU {cpu_pct:.1f} % of one core, app + units)"
                break
    return Row(
        f"most units raw at 50 Hz with zero loss, one controller 7.5 ms, in-process "
        f"({duration_s:g} s each, K = 8, 12, 16, ...)",
        f"{best} units{detail}{lossy or '; no loss up to 32'}",
        ">= 8",
        "stream --all --sim --units K --link-interval-ms 7.5 --rate 50 --mode raw",
    )


def bench_calibration(tmp: Path, seeds: range) -> list[Row]:
    hard, soft, wall, models = [], [], [], set()
    for seed in seeds:
        rec = simulate("figure-eight", rate_hz=50, duration_s=30, seed=seed, noise_ut=0.35)
        src = tmp / f"fig8-{seed}.csv"
        write_raw_recording(
            src,
            RawRecording(rec.t_s, rec.accel_mps2, rec.gyro_radps, rec.mag_ut, {"rate": "50"}),
        )
        cal = tmp / f"cal-{seed}.json"
        cmd = [console_script(), "calibrate", "--input", str(src), "--out", str(cal)]
        cmd += ["--location", "61.4978,23.7610", "--records", f"sqlite:///{tmp / 'rec.db'}"]
        _, wall_s = run(cmd)
        wall.append(wall_s)
        exported = calfile.load(cal)
        models.add(str(exported.model))
        err = calibration_error(
            exported,
            hard_iron_ut=rec.truth.board.hard_iron_ut,
            soft_iron=rec.truth.board.soft_iron,
            field_ut=rec.truth.earth.intensity_ut,
        )
        hard.append(err.hard_iron_ut)
        soft.append(err.soft_iron_pct)
    n = len(seeds)
    command = "compass-studio calibrate --input FIG8.csv --location 61.4978,23.7610 --out CAL.json"
    return [
        Row(
            f"fit of a 30 s figure-eight at 50 Hz, 0.35 uT noise ({n} seeds, model "
            f"{'/'.join(sorted(models))}): hard iron",
            f"max {max(hard):.3f} uT, mean {np.mean(hard):.3f} uT",
            "< 0.1 uT",
            command,
        ),
        Row(
            f"... soft iron (largest element of W^-1, {n} seeds)",
            f"max {max(soft):.3f} %, mean {np.mean(soft):.3f} %",
            "< 0.3 %",
            command,
        ),
        Row("... calibrate command wall time", f"median {np.median(wall):.2f} s", "", command),
    ]


def bench_live_calibration(seeds: range) -> list[Row]:
    """Replay figure-eights through the live calibrator in 0.25 s steps, as the studio does."""
    expected = expected_field(61.4978, 23.7610)
    first_accept_s: list[float] = []
    worst_accepted_ut = 0.0
    never = 0
    for seed in seeds:
        rec = simulate("figure-eight", rate_hz=50, duration_s=30, seed=seed, noise_ut=0.35)
        counts = rec.counts()
        mag_ut = counts.mag.astype(np.float64) * MAG_UT_PER_COUNT
        first: float | None = None
        with LiveCalibrator(expected=expected) as live:
            for k in range(0, len(rec.t_s), 12):
                sl = slice(k, k + 12)
                future = live.feed(
                    mag_ut[sl], rec.accel_mps2[sl], rec.t_s[sl], counts.saturated[sl]
                )
                snap = None if future is None else future.result(timeout=30)
                if snap is None or snap.report.fit is None or not snap.report.accepted:
                    continue
                err = calibration_error(
                    snap.report.fit,
                    hard_iron_ut=rec.truth.board.hard_iron_ut,
                    soft_iron=rec.truth.board.soft_iron,
                    field_ut=rec.truth.earth.intensity_ut,
                ).field_error_ut
                worst_accepted_ut = max(worst_accepted_ut, err)
                first = first if first is not None else snap.stream_time_s
        if first is None:
            never += 1
        else:
            first_accept_s.append(first)
    n = len(seeds)
    command = "bash scripts/bench.sh --only live"
    return [
        Row(
            f"live calibrator on 30 s figure-eights ({n} seeds, refit every 0.25 s): "
            "worst accepted fit",
            f"{worst_accepted_ut:.2f} uT off the truth (field error, all directions)",
            "< 2 uT at every moment",
            command,
        ),
        Row(
            "... first accepted fit after",
            f"{min(first_accept_s):.1f}-{max(first_accept_s):.1f} s; never accepted: {never}",
            "",
            command,
        ),
    ]


TAMPERE_LAT_LON = "61.4978,23.7610"


def _emulator_recording(tmp: Path, seed: int, duration_s: float = 45.0) -> Path:
    """A raw figure-eight at 50 Hz from the emulated unit over its BLE link (in-process)."""
    out = tmp / f"emu-fig8-{seed}.csv"
    cmd = [console_script(), "stream", "--sim", "--scenario", "figure-eight", "--rate", "50"]
    cmd += ["--mode", "raw", "--duration", f"{duration_s:g}", "--seed", str(seed)]
    run([*cmd, "--out", str(out)])
    return out


def _calibrate_cli(tmp: Path, src: Path, *extra: str) -> tuple[dict[str, Any], float, Path]:
    """`calibrate --input SRC --json --out CAL` through the console script: (JSON, CPU s, CAL)."""
    cal = tmp / f"{src.stem}-cal.json"
    cmd = [console_script(), "calibrate", "--input", str(src), "--json", "--out", str(cal)]
    cmd += ["--records", f"sqlite:///{tmp / 'v2-records.db'}", *extra]
    cpu0 = child_cpu_s()
    proc, _ = run(cmd)
    return json.loads(proc.stdout), child_cpu_s() - cpu0, cal


def bench_calibration_v2(tmp: Path, seeds: range) -> list[Row]:
    """Calibration v2 on the emulator: accuracy, verdict and CPU per recording, the speed of a
    10-minute recording against plain numpy, and the live calibrator's cost at 200 Hz."""
    from firmware_sim.world.board import BoardDistortion

    site = expected_field(61.4978, 23.7610)
    rows: list[Row] = []
    hard, soft, cpu = [], [], []
    for seed in seeds:
        src = _emulator_recording(tmp, seed)
        result, cpu_s, cal_path = _calibrate_cli(tmp, src, "--location", TAMPERE_LAT_LON)
        board = BoardDistortion.for_unit(seed)
        err = calibration_error(
            calfile.load(cal_path),
            hard_iron_ut=board.hard_iron_ut,
            soft_iron=board.soft_iron,
            field_ut=site.intensity_ut,
            inclination_deg=site.inclination_deg,
        )
        # the radio's mean field while streaming is a hard iron the fit rightly includes
        v_fit = np.array(result["hard_iron_uT"])
        r = board.radio_interference_ut
        dv = v_fit - board.hard_iron_ut
        beside_radio = float(np.linalg.norm(dv - (dv @ r) / (r @ r) * r))
        hard.append(err.hard_iron_ut)
        soft.append(err.soft_iron_pct)
        cpu.append(cpu_s)
        rows.append(
            Row(
                f"emulator figure-eight 45 s at 50 Hz, seed {seed}: verdict, model",
                f"{result['verdict']}, {result['model']}; hard iron {err.hard_iron_ut:.3f} uT "
                f"({beside_radio:.3f} uT beside the radio's mean field), soft iron "
                f"{err.soft_iron_pct:.3f} %, heading error {err.heading_error_deg:.2f} deg "
                f"true / {result['predicted_heading_error_deg']:.2f} deg predicted, "
                f"CPU {cpu_s:.2f} s",
                "good or acceptable",
                f"compass-studio stream --sim --scenario figure-eight --rate 50 --mode raw "
                f"--duration 45 --seed {seed} --out R.csv; compass-studio calibrate --input "
                f"R.csv --location {TAMPERE_LAT_LON} --json --out CAL.json",
            )
        )
    rows.append(
        Row(
            f"... median over {len(seeds)} emulator recordings: hard iron / soft iron / CPU",
            f"{np.median(hard):.3f} uT / {np.median(soft):.3f} % / {np.median(cpu):.2f} s",
            "hard <= 0.03 uT, soft <= 0.12 % (without radio interference)",
            "bash scripts/bench.sh --only calibration-v2",
        )
    )
    rows += _bench_long_recording(tmp)
    rows += _bench_live_200hz()
    return rows


_NUMPY_REFERENCE = """
import sys, numpy as np
with open(sys.argv[1]) as f:
    skip = 0
    for line in f:
        skip += 1
        if not line.startswith("#"):
            break
cols = [line.strip().split(",").index(c) for c in ("mx_uT", "my_uT", "mz_uT")]
d = np.loadtxt(sys.argv[1], delimiter=",", skiprows=skip, usecols=cols)
c = d.mean(0); s = np.sqrt(((d - c) ** 2).sum(1).mean()); u = (d - c) / s
x, y, z = u.T
D = np.column_stack([x*x, y*y, z*z, 2*x*y, 2*x*z, 2*y*z, x, y, z, np.ones(len(u))])
print(np.linalg.svd(D, full_matrices=False)[2][-1])
"""


def _bench_long_recording(tmp: Path) -> list[Row]:
    rec = simulate("figure-eight", rate_hz=50, duration_s=600, seed=7, noise_ut=0.35)
    src = tmp / "fig8-10min.csv"
    write_raw_recording(
        src, RawRecording(rec.t_s, rec.accel_mps2, rec.gyro_radps, rec.mag_ut, {"rate": "50"})
    )
    # side by side, alternating, three times each: the medians (a busy machine varies)
    ref_wall, ref_cpu, wall, cpu = [], [], [], []
    result: dict[str, Any] = {}
    for _ in range(3):
        cpu0 = child_cpu_s()
        _, ref_wall_s = run([sys.executable, "-c", _NUMPY_REFERENCE, str(src)])
        ref_wall.append(ref_wall_s)
        ref_cpu.append(child_cpu_s() - cpu0)
        cpu0 = child_cpu_s()
        start = time.perf_counter()
        result, _, _ = _calibrate_cli(tmp, src)
        wall.append(time.perf_counter() - start)
        cpu.append(child_cpu_s() - cpu0)
    wall_s, cpu_s = float(np.median(wall)), float(np.median(cpu))
    ref_wall_s, ref_cpu_s = float(np.median(ref_wall)), float(np.median(ref_cpu))
    command = "compass-studio calibrate --input FIG8-10MIN.csv --json"
    return [
        Row(
            "calibrate --input of a 10-minute recording at 50 Hz (30,000 rows), whole command "
            "(median of 3, alternating with the reference)",
            f"{wall_s:.2f} s wall, {cpu_s:.2f} s CPU ({result['verdict']}); fresh Python with "
            f"numpy.loadtxt + one 10-parameter fit: {ref_wall_s:.2f} s wall, {ref_cpu_s:.2f} s "
            f"CPU; ratio {wall_s / ref_wall_s:.1f}x wall, {cpu_s / ref_cpu_s:.1f}x CPU; load "
            f"average {os.getloadavg()[0]:.1f}",
            "<= 3x the numpy reference",
            command,
        )
    ]


def _bench_live_200hz() -> list[Row]:
    """The live calibrator fed a 10-minute 200 Hz stream in 0.25 s packets' worth, as the
    studio does: CPU per second of stream, early and late (it must not grow)."""
    rec = simulate("figure-eight", rate_hz=200, duration_s=600, seed=3, noise_ut=0.35)
    counts = rec.counts()
    mag_ut = counts.mag.astype(np.float64) * MAG_UT_PER_COUNT
    step = 50
    cpu_marks: list[tuple[float, float]] = []
    refits = 0
    with LiveCalibrator(expected=expected_field(61.4978, 23.7610)) as live:
        start = time.process_time()
        for k in range(0, len(rec.t_s), step):
            sl = slice(k, k + step)
            future = live.feed(mag_ut[sl], rec.accel_mps2[sl], rec.t_s[sl], counts.saturated[sl])
            if future is not None:
                future.result(timeout=30)
                refits += 1
            cpu_marks.append((float(rec.t_s[sl][-1]), time.process_time() - start))
        final = live.snapshot
    t = np.array(cpu_marks)

    def share(t0: float, t1: float) -> float:
        a, b = np.interp([t0, t1], t[:, 0], t[:, 1])
        return 100.0 * (b - a) / (t1 - t0)

    kept = final.samples_kept if final else 0
    fitted = final.samples_fitted if final else 0
    return [
        Row(
            "live calibrator at 200 Hz, refit every 0.25 s (10-minute figure-eight)",
            f"{share(10, 70):.1f} % of a core in minute 1, {share(530, 590):.1f} % in minute 9;"
            f" {refits} refits, {kept} samples kept, {fitted} fitted",
            "cheap per refit, not growing with the stream",
            "bash scripts/bench.sh --only calibration-v2",
        )
    ]


def _validation_runs() -> list[tuple[str, float, int, float]]:
    """(scenario, duration s, seed, noise uT): every run its own seed (its own noise)."""
    runs = [("figure-eight", 45.0, 100 + i, n) for i, n in enumerate([0.2, 0.35, 0.6, 1.0] * 10)]
    runs += [("figure-eight", d, 200 + i, 0.35) for i, d in enumerate([3, 5, 8, 12, 20] * 4)]
    runs += [("wrist-walk", 45.0, 300 + i, n) for i, n in enumerate([0.35, 1.0] * 3)]
    runs += [("turntable", 45.0, 400 + i, 0.35) for i in range(3)]
    runs += [("magnet-approach", 60.0, 500 + i, 0.35) for i in range(2)]
    runs += [("static-flat", 20.0, 600 + i, 0.35) for i in range(2)]
    return runs


def _predictor_table(seed_offset: int = 0) -> dict[str, list[tuple[str, float, float]]]:
    """(verdict, true, predicted heading error) of each validation run, by kind of run; every
    seed shifted by `seed_offset` (0: the README's table; other offsets: held-out boards,
    motions and noise)."""
    site = expected_field(61.4978, 23.7610)
    table: dict[str, list[tuple[str, float, float]]] = {}
    for scenario, duration_s, table_seed, noise_ut in _validation_runs():
        seed = table_seed + seed_offset
        rec = simulate(scenario, rate_hz=50, duration_s=duration_s, seed=seed, noise_ut=noise_ut)
        counts = rec.counts()
        mag_ut = counts.mag.astype(np.float64) * MAG_UT_PER_COUNT
        with LiveCalibrator(expected=site) as live:
            live.feed(mag_ut, rec.accel_mps2, rec.t_s, counts.saturated)
            snap = live.refit_now().result(timeout=60)
        assert snap is not None
        report = snap.report
        key = f"{scenario} {duration_s:g} s, {noise_ut:g} uT"
        true_deg = predicted_deg = math.nan
        if report.fit is not None:
            true_deg = calibration_error(
                report.fit,
                hard_iron_ut=rec.truth.board.hard_iron_ut,
                soft_iron=rec.truth.board.soft_iron,
                field_ut=site.intensity_ut,
                inclination_deg=site.inclination_deg,
            ).heading_error_deg
            predicted_deg = report.figures.predicted_heading_error_deg or math.inf
        table.setdefault(key, []).append((report.verdict.value, true_deg, predicted_deg))
    return table


def _scored(
    runs: list[tuple[str, float, float]],
) -> tuple[list[tuple[str, float, float]], int, int]:
    """The accepted (verdict, true, predicted) runs, how many of them have true <= predicted,
    and how many predicted <= 3 x true + 0.1 deg (the issue's two conditions)."""
    accepted = [r for r in runs if r[0] in ("good", "acceptable")]
    covered = sum(t <= p for _, t, p in accepted)
    tight = sum(p <= 3 * t + 0.1 for _, t, p in accepted)
    return accepted, covered, tight


def bench_predictor() -> list[Row]:
    """The predicted heading error against the true one (emulator ground truth) over many runs:
    each recording fed to the live calibrator whole, then its final fit."""
    table = _predictor_table()
    rows: list[Row] = []
    command = "bash scripts/bench.sh --only predictor"
    total = covered = tight = accepted_n = 0
    for key, runs in table.items():
        accepted, cov, tgt = _scored(runs)
        verdicts = ", ".join(f"{v} {sum(r[0] == v for r in runs)}" for v in _VERDICTS)
        total += len(runs)
        accepted_n += len(accepted)
        covered += cov
        tight += tgt
        worst = max((t for _, t, _ in accepted), default=math.nan)
        rows.append(
            Row(
                f"predictor, {key} ({len(runs)} runs)",
                f"{verdicts}; of accepted: true <= predicted {cov}/{len(accepted)}, predicted "
                f"<= 3 true + 0.1 deg {tgt}/{len(accepted)}; worst true {worst:.2f} deg",
                "",
                command,
            )
        )
    rows.append(
        Row(
            f"predictor, all {total} runs: accepted fits whose true heading error <= predicted",
            f"{covered}/{accepted_n} ({100 * covered / max(accepted_n, 1):.0f} %); predicted <= "
            f"3 x true + 0.1 deg: {tight}/{accepted_n}",
            ">= 95 %; all",
            command,
        )
    )
    return rows


def _process_per_core() -> ProcessPoolExecutor:
    """A pool of one process per core for the accuracy benchmarks' independent runs, started by
    spawn (the live calibrator's worker threads must not be forked)."""
    from multiprocessing import get_context

    return ProcessPoolExecutor(max(os.cpu_count() or 1, 1), mp_context=get_context("spawn"))


#: seed offsets of the held-out validation tables (the README's table is offset 0): 230 tables,
#: so the pooled coverage is known to +-0.2 % (one 52-fit table's binomial SE is 3 %)
_HELD_OUT_OFFSETS = range(1000, 230001, 1000)


def bench_predictor_held_out() -> list[Row]:
    """`bench_predictor`'s 73 runs again on held-out seeds (230 tables: other boards, motions
    and noise, none used to design the predictor), pooled by kind of run; the tables are
    computed in one process per core (about 5 s of CPU each)."""
    pooled: dict[str, list[tuple[str, float, float]]] = {}
    with _process_per_core() as pool:
        for table in pool.map(_predictor_table, _HELD_OUT_OFFSETS):
            for key, runs in table.items():
                pooled.setdefault(key, []).extend(runs)
    command = "bash scripts/bench.sh --only predictor-held-out"
    rows: list[Row] = []
    covered = tight = accepted_n = total = 0
    for key, runs in pooled.items():
        accepted, cov, tgt = _scored(runs)
        total += len(runs)
        accepted_n += len(accepted)
        covered += cov
        tight += tgt
        if accepted:
            rows.append(
                Row(
                    f"predictor held out, {key} ({len(runs)} runs)",
                    f"{len(accepted)} accepted; true <= predicted {cov} "
                    f"({100 * cov / len(accepted):.1f} %), predicted <= 3 true + 0.1 deg {tgt}",
                    "",
                    command,
                )
            )
    se_pct = 100 * math.sqrt(0.95 * 0.05 / max(accepted_n, 1))
    rows.append(
        Row(
            f"predictor held out, all {total} runs ({len(_HELD_OUT_OFFSETS)} tables of "
            f"{len(_validation_runs())}, seeds + {_HELD_OUT_OFFSETS[0]}..{_HELD_OUT_OFFSETS[-1]})",
            f"{accepted_n} accepted; true <= predicted {covered} "
            f"({100 * covered / max(accepted_n, 1):.2f} %, binomial SE at 95 %: {se_pct:.2f}); "
            f"predicted <= 3 x true + 0.1 deg {tight} ({100 * tight / max(accepted_n, 1):.1f} %)",
            ">= 95 %; all",
            command,
        )
    )
    return rows


_VERDICTS = ("good", "acceptable", "poor", "refused")

#: (duration s, noise uT, motion seed): fixed emulated figure-eights for `bench_predictor_draws`
_DRAW_CASES = ((45.0, 0.35, 101), (45.0, 1.0, 101), (10.0, 0.35, 217), (20.0, 0.6, 209))


def bench_predictor_draws(draws: int = 5000) -> list[Row]:
    """The predictor's own calibration, precise where `bench_predictor` (one draw per run) is
    not: one emulated motion per case, `draws` fresh noise draws (Gaussian, quantised to the
    0.1 uT count), all-sample 10-parameter fits. Coverage (true <= predicted 95 % worst case),
    tightness, and the fit's noise bias: the largest |mean heading error| over the poses, against
    the largest spread (std) over the draws. One process per core, a case each."""
    with _process_per_core() as pool:
        return list(pool.map(_predictor_draw_case, _DRAW_CASES, [draws] * len(_DRAW_CASES)))


def _predictor_draw_case(case: tuple[float, float, int], draws: int) -> Row:
    from compass_studio.calibration import fit_scatter, scatter_of
    from compass_studio.calibration.heading_error import device_fields, heading_errors_deg, predict

    duration_s, noise_ut, seed = case
    site = expected_field(61.4978, 23.7610)
    rec = simulate("figure-eight", rate_hz=50, duration_s=duration_s, seed=seed, noise_ut=0.0)
    board = rec.truth.board
    raw_pose = (
        device_fields(site.intensity_ut, site.inclination_deg) @ board.soft_iron.T
        + board.hard_iron_ut
    )
    rng = np.random.default_rng(seed)
    errors, predicted = [], []
    for _ in range(draws):
        noisy = rec.mag_ut + noise_ut * rng.standard_normal(rec.mag_ut.shape)
        fit = fit_scatter(scatter_of(np.round(noisy / MAG_UT_PER_COUNT) * MAG_UT_PER_COUNT), 10)
        errors.append(heading_errors_deg(fit.apply(raw_pose)))
        predicted.append(predict(fit, site.inclination_deg).worst_deg)
    e, p = np.array(errors), np.array(predicted)
    true = np.max(np.abs(e), axis=1)
    se_pct = 100 * math.sqrt(0.95 * 0.05 / draws)
    return Row(
        f"predictor, one {duration_s:g} s figure-eight (seed {seed}) at {noise_ut:g} uT, "
        f"{draws} noise draws",
        f"true <= predicted {100 * np.mean(true <= p):.1f} % (SE {se_pct:.1f}); predicted <= 3 x "
        f"true + 0.1 deg {100 * np.mean(p <= 3 * true + 0.1):.1f} %; median true / predicted "
        f"{np.median(true):.3f} / {np.median(p):.3f} deg; noise bias "
        f"{np.max(np.abs(e.mean(axis=0))):.3f} deg (spread {np.max(e.std(axis=0)):.3f})",
        ">= 95 %; all",
        "bash scripts/bench.sh --only predictor-draws",
    )


def bench_inertial(tmp: Path, seeds: range) -> list[Row]:
    """`calibrate --sensor accel|gyro --input` of emulated six-face recordings (36 s at 50 Hz,
    each face held 4 s) on boards with accelerometer errors, against the emulator's truth."""
    from firmware_sim.world.board import BoardDistortion

    bias, diag, cross, gyro, verdicts = [], [], [], [], []
    for seed in seeds:
        board = BoardDistortion.for_unit(seed).with_accel_errors(seed)
        rec = simulate("six-face", rate_hz=50, duration_s=36, seed=seed, board=board)
        src = tmp / f"six-face-{seed}.csv"
        write_raw_recording(
            src, RawRecording(rec.t_s, rec.accel_mps2, rec.gyro_radps, rec.mag_ut, {"rate": "50"})
        )
        out = {}
        for sensor in ("accel", "gyro"):
            cmd = [console_script(), "calibrate", "--input", str(src), "--sensor", sensor]
            cmd += ["--json", "--records", f"sqlite:///{tmp / 'inertial.db'}"]
            proc, _ = run(cmd)
            out[sensor] = json.loads(proc.stdout)
        scale = np.array(out["accel"]["scale"])
        bias.append(np.abs(np.array(out["accel"]["bias_mps2"]) - board.accel_bias_mps2).max())
        diag.append(100 * np.abs(np.diag(scale) - np.diag(board.accel_scale)).max())
        cross.append(100 * np.abs(scale - board.accel_scale).max())
        gyro.append(np.abs(np.array(out["gyro"]["bias_radps"]) - board.gyro_bias_radps).max())
        verdicts.append(f"{out['accel']['verdict']}/{out['gyro']['verdict']}")
    command = "compass-studio calibrate --input SIX-FACE.csv --sensor accel (and gyro) --json"
    n = len(seeds)
    return [
        Row(
            f"accelerometer from a six-face recording ({n} boards: bias up to 0.15 m/s^2, scale "
            "1 %, cross-axis 0.5 %; noise as the part)",
            f"bias error max {max(bias):.4f} m/s^2; scale diagonal error max {max(diag):.3f} %; "
            f"largest scale element error {max(cross):.3f} % (the cross-axis terms six faces "
            f"cannot fix); verdicts accel/gyro {', '.join(verdicts)}",
            "",
            command,
        ),
        Row(
            f"gyroscope bias from the same holds ({n} boards, bias up to 0.0035 rad/s)",
            f"bias error max {max(gyro):.6f} rad/s ({np.degrees(max(gyro)):.4f} deg/s)",
            "",
            command,
        ),
    ]


def bench_inertial_write(tmp: Path, seeds: range) -> list[Row]:
    """`calibrate --sim --accel-errors --sensor accel --write` (40 s of the six-face motion at
    50 Hz) per seed: written or not, and the firmware's tilt with what was written."""
    from firmware_sim.device.heading_accuracy import accel_tilt_error_deg
    from firmware_sim.world.board import BoardDistortion

    written, raw, fixed, wall = 0, [], [], []
    for seed in seeds:
        cmd = [console_script(), "calibrate", "--sim", "--accel-errors", "--seed", str(seed)]
        cmd += ["--sensor", "accel", "--write", "--duration", "40", "--json"]
        cmd += ["--records", f"sqlite:///{tmp / 'inertial-write.db'}"]
        proc, wall_s = run(cmd)  # a failed write-back (exit 1) stops the benchmark
        wall.append(wall_s)
        result = json.loads(proc.stdout.splitlines()[-1])
        written += bool(result["written"])
        board = BoardDistortion.for_unit(seed).with_accel_errors(seed)
        raw.append(accel_tilt_error_deg(board))
        fixed.append(
            accel_tilt_error_deg(board, result["bias_mps2"], result["scale"])
            if result["written"]
            else float("nan")
        )
    n = len(seeds)
    return [
        Row(
            f"accelerometer calibrated live and written (`--sim --accel-errors`, {n} seeds, "
            "40 s six-face): the firmware's tilt on the turntable's still poses (median of the "
            "larger of roll and pitch error)",
            f"written {written}/{n}; raw {', '.join(f'{v:.2f}' for v in raw)} deg -> "
            f"{', '.join(f'{v:.2f}' for v in fixed)} deg with the written calibration; "
            f"command wall time {min(wall):.1f}-{max(wall):.1f} s",
            "written; tilt error down",
            "compass-studio calibrate --sim --accel-errors --seed N --sensor accel --write "
            "--duration 40 --json",
        )
    ]


def bench_c_sizes() -> list[Row]:
    proc, _ = run(["bash", str(REPO / "firmware_sim" / "c" / "check.sh")])
    sizes = re.findall(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+(\S+)$", proc.stdout, re.M)
    return [
        Row(
            f"Cortex-M4F {Path(name).name} (.text/.data/.bss)",
            f"{text} / {data} / {bss} bytes",
            "",
            "bash firmware_sim/c/check.sh",
        )
        for text, data, bss, name in sizes
    ]


def _cpu_ms_per_sample(unit: Any, n: int, per_call: int) -> float:
    start = time.process_time()
    for _ in range(n // per_call):
        unit.advance(per_call, mtu=247)
    return 1000.0 * (time.process_time() - start) / n


def bench_speed() -> list[Row]:
    """In-process speed of the pieces the tests only count: the firmware module's batch, the
    physics and the emulated unit (figures the tests print but do not assert)."""
    from firmware_sim.device.native import FirmwareCompass
    from firmware_sim.device.unit import EmulatedUnit
    from protocol import COMPASS_CTRL, COMPASS_INTERVAL, Ctrl, Interval

    start = time.perf_counter()
    rec = simulate("wrist-walk", rate_hz=100, duration_s=600, seed=1)
    counts = rec.counts()
    simulate_s = time.perf_counter() - start
    compass = FirmwareCompass(rate_hz=100, tilt="gyro")
    start = time.perf_counter()
    out = compass.update_batch(counts.mag, counts.accel, counts.gyro)
    batch_s = time.perf_counter() - start
    idle = EmulatedUnit(scenario="wrist-walk", seed=3)
    idle.advance(50)
    idle_ms = _cpu_ms_per_sample(idle, 1500, 5)
    streaming = {}
    for rate in (50, 200):
        unit = EmulatedUnit(scenario="wrist-walk", seed=3)
        unit.write(COMPASS_INTERVAL, bytes(Interval(rate)))
        unit.write(COMPASS_CTRL, bytes(Ctrl(streaming=True, filter_on=True, raw_on=True)))
        unit.set_radio_activity(True)
        unit.advance(rate)
        streaming[rate] = _cpu_ms_per_sample(unit, 10 * rate, 2)
    n = len(rec.t_s)
    return [
        Row(
            "physics: simulate + counts, 10 min wrist-walk at 100 Hz",
            f"{simulate_s:.2f} s ({n} samples)",
            "< 1 s",
            "bash scripts/bench.sh --only speed",
        ),
        Row(
            "firmware module: update_batch, 10 min at 100 Hz, gyro tilt",
            f"{batch_s:.2f} s ({1e6 * batch_s / n:.2f} us/sample, {len(out.packets)} packets)",
            "< 10 s",
            "bash scripts/bench.sh --only speed",
        ),
        Row(
            "emulated unit CPU per sample: idle (step counter) / streaming 50 Hz / 200 Hz",
            f"{idle_ms:.3f} / {streaming[50]:.3f} / {streaming[200]:.3f} ms",
            "< 0.2 / < 0.5 / < 0.5 ms",
            "bash scripts/bench.sh --only speed",
        ),
    ]


async def _link_figures(interval_ms: float | None, seconds: float) -> tuple[float, float, int]:
    """Read round trip (ms, median of 20) and notification latency median (ms) on the virtual
    radio, an emulated unit at 200 Hz; and the samples received."""
    import asyncio
    import statistics

    from bleak import BleakClient, BleakScanner

    from firmware_sim.device.unit import EmulatedUnit
    from firmware_sim.radio.bleak_backend import bumble_backend_kwargs
    from firmware_sim.radio.virtual_radio import VirtualRadio
    from protocol.gatt import COMPASS_CTRL, COMPASS_DATA, COMPASS_INTERVAL
    from protocol.messages import Ctrl, HeadingPacket, Interval

    radio = VirtualRadio(interval_ms=interval_ms)
    try:
        unit = EmulatedUnit(serial=0x0A11, scenario="wrist-walk", seed=3)
        peripheral = await radio.add_unit(unit)
        produced: dict[int, float] = {}
        latencies_s: list[float] = []

        def on_record(record: Any) -> None:
            if record.characteristic == COMPASS_DATA:
                produced[record.sample_counter] = record.produced_s

        def on_data(_char: Any, data: bytearray) -> None:
            first = HeadingPacket.from_bytes(bytes(data)).first_counter
            due = produced.pop(first, None)
            if due is not None:
                latencies_s.append(asyncio.get_running_loop().time() - due)

        peripheral.on_notification = on_record
        kwargs = bumble_backend_kwargs(radio)
        device = await BleakScanner.find_device_by_name(unit.name, timeout=10.0, **kwargs.scanner)
        if device is None:
            raise SystemExit("the emulated unit was not found on the virtual radio")
        async with BleakClient(device, **kwargs.client) as client:
            reads_ms = []
            for _ in range(20):
                start = time.perf_counter()
                await client.read_gatt_char(COMPASS_CTRL.uuid)
                reads_ms.append(1000.0 * (time.perf_counter() - start))
            await client.start_notify(COMPASS_DATA.uuid, on_data)
            await client.write_gatt_char(COMPASS_INTERVAL.uuid, bytes(Interval(200)), True)
            await client.write_gatt_char(COMPASS_CTRL.uuid, bytes(Ctrl(streaming=True)), True)
            await asyncio.sleep(seconds)
            await client.write_gatt_char(COMPASS_CTRL.uuid, bytes(Ctrl()), True)
        median_ms = 1000.0 * statistics.median(latencies_s) if latencies_s else float("nan")
        return statistics.median(reads_ms), median_ms, 8 * len(latencies_s)
    finally:
        await radio.close()


def bench_link(duration_s: float) -> list[Row]:
    """The virtual radio's timed link against the instant one (in-process, bleak over Bumble)."""
    import asyncio

    rows = []
    seconds = min(duration_s, 5.0)
    for label, interval_ms, target in (
        ("timed link 7.5 ms", 7.5, ">= 7.5 / 0.5-12 ms (waits for a connection event)"),
        ("instant link", None, "< 5 / < 5 ms"),
    ):
        read_ms, latency_ms, samples = asyncio.run(_link_figures(interval_ms, seconds))
        rows.append(
            Row(
                f"{label}, emulated unit at 200 Hz for {seconds:g} s: read round trip / "
                "notification latency median",
                f"{read_ms:.2f} / {latency_ms:.2f} ms ({samples} samples)",
                target,
                "bash scripts/bench.sh --only link",
            )
        )
    return rows


def bench_studio(soak_s: float) -> list[Row]:
    """The studio's soak in the free-core and busy-core conditions (scripts/bench_studio.py):
    one row per condition with every figure of the soak."""
    proc, _ = run(
        [sys.executable, str(REPO / "scripts" / "bench_studio.py"), "--seconds", f"{soak_s:g}"],
        timeout_s=4 * soak_s + 300,
    )
    rows = []
    for line in proc.stdout.splitlines():
        r = json.loads(line)
        label = "free core" if r["condition"] == "free" else "core shared with a spinning process"
        width, height = r["min_window_px"]
        figure = (
            f"fps {r['fps']}, frame p50/p99 {r['frame_ms_p50']}/{r['frame_ms_p99']} ms, "
            f"loop lag p99 {r['loop_lag_ms_p99']} ms, CPU {r['cpu_pct']} % of a core, "
            f"received {r['received']}, lost {r['lost']}, status read p50/max "
            f"{r['gatt_read_ms_p50']}/{r['gatt_read_ms_max']} ms, min window {width}x{height}"
            + (f", write-back {r['writeback_ms']} ms" if "writeback_ms" in r else "")
        )
        target = ", ".join(f"{key} {goal}" for key, goal in r["goals"].items())
        rows.append(
            Row(
                f"studio soak {soak_s:g} s, 200 Hz heading + raw, calibration live, {label}",
                figure,
                target + ", min window within 1366x740",
                "bash scripts/bench.sh --only studio",
            )
        )
    return rows


def bench_studio_batch() -> list[Row]:
    """The studio's Run batch on K = 3 and 8 emulated units (scripts/bench_studio_batch.py)."""
    rows = []
    for units in (3, 8):
        script = REPO / "scripts" / "bench_studio_batch.py"
        proc, _ = run([sys.executable, str(script), "--units", str(units)], timeout_s=600)
        r = json.loads(proc.stdout.splitlines()[-1])
        verdicts = ", ".join(f"{n} {v}" for v, n in r["verdicts"].items() if n)
        rows.append(
            Row(
                f"studio Run batch, {units} emulated units (second process), 50 Hz raw, "
                f"{r['duration_s']:g} s each, write when accepted",
                f"studio CPU {r['cpu_pct']} % of a core, display {r['display_ticks_per_s']} "
                f"ticks/s, tile refresh p50/p99 {r['tile_refresh_ms_p50']}/"
                f"{r['tile_refresh_ms_p99']} ms, received {r['received']}, lost {r['lost']}; "
                f"{verdicts}, {r['written']} written, {r['failed']} failed "
                f"(load {r['load_avg_1min']:.1f})",
                "every unit reported; tiles a small share of a 33 ms frame",
                f"python scripts/bench_studio_batch.py --units {units}",
            )
        )
    return rows


def _heading_figure(st: dict[str, float], n: int) -> str:
    if n == 0:
        return "none"
    return f"{st['rms']:.2f} / {st['p95']:.2f} / {st['max']:.1f} deg ({n})"


def bench_heading(seeds: range) -> list[Row]:
    """Heading accuracy against the emulator's truth on every scenario, ours per tilt mode,
    x-io Fusion and the ideal thesis formulas (scripts/bench_heading.py, its docstring says how)."""
    cmd = [sys.executable, str(REPO / "scripts" / "bench_heading.py"), "--json", "--seeds"]
    proc, _ = run(cmd + [str(s) for s in seeds], timeout_s=1800)
    command = f"python scripts/bench_heading.py --seeds {' '.join(str(s) for s in seeds)}"
    rows = []
    for line in proc.stdout.splitlines():
        r = json.loads(line)
        if r["kind"] == "accuracy":
            figure = (
                f"still RMS / p95 / max {_heading_figure(r['still'], r['still_n'])}; moving "
                f"{_heading_figure(r['moving'], r['moving_n'])}; without a heading "
                f"{r['invalid']} of {r['scored']}"
            )
            what = f"heading vs truth, {r['scenario']}: {r['algorithm']}"
            rows.append(Row(what, figure, "ours at or below Fusion", command))
        elif r["kind"] == "stream-start":
            settle = ", ".join(
                "never (30 s)" if math.isinf(v) else f"{v:.1f} s" for v in r["settle_s"]
            )
            what = f"after a stream start (static-flat), 1 s RMS < 2 deg: {r['algorithm']}"
            rows.append(Row(what, settle, "", command))
        else:
            back = ", ".join(
                "never" if math.isinf(v) else f"{v:.1f} s" for v in r["recovered_after_s"]
            )
            before = ", ".join(f"{v:.2f}" for v in r["before_rms_deg"])
            what = f"hard-iron step 9 uT at 60 s, figure-eight: {r['algorithm']}"
            figure = f"back within max(1.5x, +1 deg) of {before} deg after {back}"
            rows.append(Row(what, figure, "<= 45 s", command))
    return rows


def bench_studio_views() -> list[Row]:
    """The heading view's and compass rose's CPU per frame, and opening a recording for replay
    in the studio (scripts/bench_studio_views.py, offscreen)."""
    proc, _ = run([sys.executable, str(REPO / "scripts" / "bench_studio_views.py")])
    r = json.loads(proc.stdout.splitlines()[-1])
    costs = r["heading_refresh_ms"]
    command = "bash scripts/bench.sh --only studio-views"
    load = f" (load {r['load_1min']:.1f})"
    return [
        Row(
            "studio heading view (readout, compass rose, plot), CPU per frame at 200 Hz",
            f"{costs['10']} / {costs['30']} / {costs['120']} ms for a 10 s / 30 s / 2 min "
            f"window; a compass rose paint {r['rose_paint_ms']} ms" + load,
            "a small share of the 33 ms frame",
            command,
        ),
        Row(
            "studio: open a 10 min 100 Hz recording for replay (read + firmware)",
            f"{r['replay_open_s']} s wall, {r['replay_open_cpu_s']} s CPU "
            f"({r['replay_samples']} samples)" + load,
            "< 5 s",
            command,
        ),
    ]


BENCHMARKS: dict[str, Callable[[Path, argparse.Namespace], list[Row]]] = {
    "studio": lambda _tmp, a: bench_studio(a.soak_s),
    "studio-views": lambda _tmp, _a: bench_studio_views(),
    "studio-batch": lambda _tmp, _a: bench_studio_batch(),
    "replay": lambda tmp, _a: bench_replay(tmp),
    "stream": lambda tmp, a: bench_stream_in_process(tmp, a.stream_s),
    "tcp": lambda tmp, a: bench_stream_tcp(tmp, a.stream_s),
    "tray": lambda tmp, a: bench_tray(tmp, a.tray_s),
    "calibration": lambda tmp, a: bench_calibration(tmp, range(a.seeds)),
    "live": lambda _tmp, a: bench_live_calibration(range(a.seeds)),
    "firmware": lambda _tmp, _a: bench_c_sizes(),
    "speed": lambda _tmp, _a: bench_speed(),
    "link": lambda _tmp, a: bench_link(a.stream_s),
    "calibration-v2": lambda tmp, a: bench_calibration_v2(tmp, range(1, a.seeds + 1)),
    "predictor": lambda _tmp, _a: bench_predictor(),
    "predictor-draws": lambda _tmp, _a: bench_predictor_draws(),
    "predictor-held-out": lambda _tmp, _a: bench_predictor_held_out(),
    "inertial": lambda tmp, a: bench_inertial(tmp, range(1, a.seeds + 1)),
    "inertial-write": lambda tmp, a: bench_inertial_write(tmp, range(min(a.seeds, 3))),
    "replay-1gb": lambda tmp, a: bench_replay_1gb(tmp, a.big_gb),
    "heading": lambda _tmp, a: bench_heading(range(min(a.seeds, 3))),
}
#: Run only when named with --only (minutes, and 2 GB of disk).
OPT_IN = frozenset({"replay-1gb"})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHMARKS), default=None)
    parser.add_argument("--stream-s", type=float, default=60.0, help="stream length (s)")
    parser.add_argument("--seeds", type=int, default=5, help="figure-eight seeds")
    parser.add_argument(
        "--big-gb", type=float, default=1.0, help="replay-1gb: the recording's size (GB)"
    )
    parser.add_argument("--soak-s", type=float, default=40.0, help="studio soak length (s)")
    parser.add_argument("--tray-s", type=float, default=30.0, help="tray stream length (s)")
    args = parser.parse_args()
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="compass-bench-") as tmp:
        for name in args.only or [name for name in BENCHMARKS if name not in OPT_IN]:
            print(f"running {name} ...", file=sys.stderr, flush=True)
            rows += BENCHMARKS[name](Path(tmp), args)
    cpu = platform.processor() or platform.machine()
    print(f"Measured {time.strftime('%Y-%m-%d')} on {os.cpu_count()} cores ({cpu}), ", end="")
    print(f"Python {platform.python_version()}, by `bash scripts/bench.sh`.\n")
    print("| what | measured | target | command |")
    print("|---|---|---|---|")
    for row in rows:
        print(f"| {row.what} | {row.figure} | {row.target} | `{row.command}` |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
