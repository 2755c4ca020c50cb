"""The long stream soak: `compass-studio stream` at 200 Hz raw for 30 minutes against an emulated
unit that loses 1 % of its notifications and whose process is killed and restarted every
5 minutes; prints one JSON line with the stream's summary, its gaps, and the stream process's
memory at the start and the end.

Run with `.venv/bin/python scripts/soak_stream.py` (defaults: --minutes 30 --drop-every-s 300);
not part of the test run. The unit is restarted on the same port, so the stream's reconnect
(the one schedule: 0.5 s, doubling, at most 2 s) finds it again; every outage is a gap.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

RSS_FIELD = "VmRSS:"


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(RSS_FIELD):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _serve(port: int, nvm_dir: Path, loss: float) -> subprocess.Popen[str]:
    args = [
        sys.executable, "-m", "firmware_sim", "serve", "--hci", f"tcp-server:127.0.0.1:{port}",
        "--scenario", "wrist-walk", "--nvm-dir", str(nvm_dir), "--lose-notifications", str(loss),
    ]  # fmt: skip
    process = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True
    )
    assert process.stdout is not None
    line = process.stdout.readline()
    if "listening" not in line:
        raise SystemExit(f"the emulator did not start: {line!r}")
    return process


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def soak(minutes: float, drop_every_s: float, loss: float) -> dict[str, Any]:
    studio = shutil.which("compass-studio", path=str(Path(sys.executable).parent))
    if studio is None:
        raise SystemExit("compass-studio is not installed: run bash scripts/bootstrap.sh")
    port = _free_port()
    duration_s = minutes * 60.0
    with tempfile.TemporaryDirectory() as tmp:
        unit = _serve(port, Path(tmp), loss)
        out = Path(tmp) / "soak.csv"
        args = [
            studio, "stream", "--hci", f"tcp-client:127.0.0.1:{port}", "--rate", "200",
            "--mode", "raw", "--duration", f"{duration_s:g}", "--out", str(out), "--json",
        ]  # fmt: skip
        stream = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        start = time.monotonic()
        time.sleep(min(10.0, duration_s / 4))
        rss_start = _rss_kib(stream.pid)
        rss_end = rss_start
        drops = 0
        next_drop = start + drop_every_s
        while stream.poll() is None:
            if time.monotonic() >= next_drop and time.monotonic() < start + duration_s - 5:
                unit.kill()
                unit.wait()
                time.sleep(0.5)
                unit = _serve(port, Path(tmp), loss)
                drops += 1
                next_drop += drop_every_s
            rss_end = _rss_kib(stream.pid) or rss_end  # the last reading while it ran
            time.sleep(0.5)
        stdout, stderr = stream.communicate()
        unit.kill()
        unit.wait()
        rows = sum(1 for line in out.read_text().splitlines() if line and line[0].isdigit())
    summary = json.loads(stdout.strip().splitlines()[-1]) if stdout.strip() else {}
    return {
        "minutes": minutes,
        "exit_status": stream.returncode,
        "link_drops": drops,
        "rss_kib_start": rss_start,
        "rss_kib_end": rss_end,
        "rows_in_file": rows,
        "summary": summary,
        "stderr": stderr.strip()[-300:],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--drop-every-s", type=float, default=300.0)
    parser.add_argument("--lose", type=float, default=0.01, help="notification loss fraction")
    args = parser.parse_args(argv)
    result = soak(args.minutes, args.drop_every_s, args.lose)
    sys.stdout.write(json.dumps(result, separators=(",", ":")) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
