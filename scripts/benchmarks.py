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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from compass_studio.calibration import LiveCalibrator, calfile, expected_field
from compass_studio.calibration.groundtruth import calibration_error
from compass_studio.recording import RawRecording, read_heading_csv, write_raw_recording
from firmware_sim.physics import simulate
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


def bench_studio(soak_s: float) -> list[Row]:
    """The studio's soak in the free-core and busy-core conditions (scripts/bench_studio.py)."""
    proc, _ = run(
        [sys.executable, str(REPO / "scripts" / "bench_studio.py"), "--seconds", f"{soak_s:g}"],
        timeout_s=4 * soak_s + 300,
    )
    rows = []
    for line in proc.stdout.splitlines():
        result = json.loads(line)
        condition, goals = result["condition"], result["goals"]
        label = "free core" if condition == "free" else "core shared with a busy process"
        command = f"bash scripts/bench.sh --only studio  # {result['command']}"
        for key in (
            "fps", "frame_ms_p50", "frame_ms_p99", "loop_lag_ms_p99", "cpu_pct", "received",
            "lost", "gatt_read_ms_p50", "gatt_read_ms_max", "min_window_px", "writeback_ms",
        ):  # fmt: skip
            if key in result:
                rows.append(
                    Row(f"studio soak {soak_s:g} s at 200 Hz raw, {label}: {key}",
                        str(result[key]), goals.get(key, ""), command)
                )  # fmt: skip
    return rows


BENCHMARKS: dict[str, Callable[[Path, argparse.Namespace], list[Row]]] = {
    "studio": lambda _tmp, a: bench_studio(a.soak_s),
    "replay": lambda tmp, _a: bench_replay(tmp),
    "stream": lambda tmp, a: bench_stream_in_process(tmp, a.stream_s),
    "tcp": lambda tmp, a: bench_stream_tcp(tmp, a.stream_s),
    "calibration": lambda tmp, a: bench_calibration(tmp, range(a.seeds)),
    "live": lambda _tmp, a: bench_live_calibration(range(a.seeds)),
    "firmware": lambda _tmp, _a: bench_c_sizes(),
    "replay-1gb": lambda tmp, a: bench_replay_1gb(tmp, a.big_gb),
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
