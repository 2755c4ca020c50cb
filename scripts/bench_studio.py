"""The studio's liveness benchmark: `compass-studio --soak` in two conditions, printed as rows.

Run with `bash scripts/bench.sh --only studio` (or `.venv/bin/python scripts/bench_studio.py`).
The emulated unit runs as its own `python -m firmware_sim serve` pinned to core 1; the studio
(offscreen Qt platform: a real window painted into a backing store, no X server) is pinned to
core 0 and joins the unit over `--hci tcp-client`:
- free: nothing else on core 0;
- busy: a spinning process shares core 0 with the studio, and the soak also writes the
  calibration once the verdict allows it (`--soak-write`).
Each prints the soak's JSON object; targets are beside the figures, nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

LISTENING = re.compile(r"listening on tcp-server:(?P<address>\S+)")

#: (key, target) of the goals, per condition
GOALS = {
    "free": {"fps": ">= 30", "cpu_pct": "<= 35", "loop_lag_ms_p99": "<= 30", "lost": "= 0"},
    "busy": {
        "fps": ">= 20",
        "loop_lag_ms_p99": "<= 60",
        "lost": "= 0",
        "gatt_read_ms_p50": "<= 150",
        "writeback_ms": "< 2000",
    },
}


def _taskset(core: int) -> list[str]:
    return ["taskset", "-c", str(core)] if shutil.which("taskset") and os.cpu_count() else []


@contextlib.contextmanager
def _serve(nvm_dir: Path) -> Iterator[str]:
    args = [
        *_taskset(1),
        sys.executable, "-m", "firmware_sim", "serve", "--hci", "tcp-server:127.0.0.1:0",
        "--scenario", "figure-eight", "--nvm-dir", str(nvm_dir), "--exit-with-stdin",
    ]  # fmt: skip
    process = subprocess.Popen(
        args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        assert process.stdout is not None
        match = LISTENING.search(process.stdout.readline())
        if match is None:
            raise SystemExit("the emulator did not start")
        yield f"tcp-client:{match['address']}"
    finally:
        process.terminate()
        process.wait(10)


@contextlib.contextmanager
def _spinner(core: int) -> Iterator[None]:
    process = subprocess.Popen([*_taskset(core), sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        process.kill()
        process.wait()


def soak(condition: str, seconds: float, rate_hz: int) -> dict[str, Any]:
    studio = shutil.which("compass-studio", path=str(Path(sys.executable).parent))
    if studio is None:
        raise SystemExit("compass-studio is not installed: run bash scripts/bootstrap.sh")
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
    with tempfile.TemporaryDirectory() as tmp, _serve(Path(tmp)) as moniker:
        args = [
            *_taskset(0), studio, "--hci", moniker, "--soak", f"{seconds:g}",
            "--rate", str(rate_hz), "--mode", "raw", "--json",
        ]  # fmt: skip
        spin = _spinner(0) if condition == "busy" else contextlib.nullcontext()
        if condition == "busy":
            args.append("--soak-write")
        with spin:
            proc = subprocess.run(
                args, capture_output=True, text=True, env=env, timeout=seconds + 120, check=False
            )
    if proc.returncode != 0:
        raise SystemExit(f"soak ({condition}) failed ({proc.returncode}): {proc.stderr[-500:]}")
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    result["condition"] = condition
    result["command"] = " ".join(["QT_QPA_PLATFORM=offscreen", *args[len(_taskset(0)) :]])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="soak length (40)")
    parser.add_argument("--rate", type=int, default=200)
    parser.add_argument("--only", choices=sorted(GOALS), nargs="*", default=sorted(GOALS))
    args = parser.parse_args(argv)
    for condition in args.only:
        result = soak(condition, args.seconds, args.rate)
        result["goals"] = GOALS[condition]
        sys.stdout.write(json.dumps(result, separators=(",", ":")) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
