"""`compass-studio stream` under faults, through the installed console script: the emulator's
controller process killed and restarted (the stream reconnects until its duration ends and
marks the gap), killed for good (exit 1, what was received kept), and SIGINT / SIGTERM /
SIGHUP (the file finalised with a `# stopped:` line, exit 128 + the signal)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from compass_studio.files.recording import read_heading_csv
from tests.support.cli import console_script

RATE_HZ = 50


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Serve:
    """`python -m firmware_sim serve` on a fixed port, killed and started again at will."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.process: subprocess.Popen[str] | None = None

    @property
    def moniker(self) -> str:
        return f"tcp-client:127.0.0.1:{self.port}"

    def start(self) -> None:
        deadline = time.monotonic() + 30.0
        while True:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "firmware_sim", "serve", "--hci",
                 f"tcp-server:127.0.0.1:{self.port}"],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            )  # fmt: skip
            assert self.process.stdout is not None
            line = self.process.stdout.readline()
            if line.startswith("listening on"):
                return
            self.process.wait(timeout=10)
            self._close_pipe()
            assert time.monotonic() < deadline, "serve did not start again on its port"
            time.sleep(0.2)

    def kill(self) -> None:
        """As if the controller process crashed (no clean disconnect)."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        self._close_pipe()

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        self._close_pipe()

    def _close_pipe(self) -> None:
        """A finished process's stdout pipe is closed at once (warnings are errors: an open one
        is a ResourceWarning in whichever test the garbage collector happens to run)."""
        if self.process is not None and self.process.stdout is not None:
            self.process.stdout.close()


@pytest.fixture()
def serve() -> Iterator[Serve]:
    server = Serve(_free_port())
    server.start()
    try:
        yield server
    finally:
        server.stop()


def _stream(*args: str | Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [console_script(), "stream", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_rows(directory: Path, name: str, min_bytes: int, timeout_s: float = 60.0) -> None:
    """Until the stream's temporary file holds data (it is written as the stream goes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sizes = [p.stat().st_size for p in directory.glob(f".{name}.*.tmp")]
        if sizes and max(sizes) >= min_bytes:
            return
        time.sleep(0.1)
    raise AssertionError(f"no data in {directory}/.{name}.*.tmp within {timeout_s} s")


def _gap_lines(path: Path) -> list[tuple[int, str]]:
    lines = path.read_text().splitlines()
    return [(i, line) for i, line in enumerate(lines) if line.startswith("# gap: ")]


def test_the_link_comes_back_after_the_controller_process_restarts(
    serve: Serve, tmp_path: Path
) -> None:
    out = tmp_path / "h.csv"
    duration_s = 24  # the restart takes a few seconds; on a loaded machine, several more
    proc = _stream("--hci", serve.moniker, "--rate", RATE_HZ, "--duration", duration_s,
                   "--out", out, "--json")  # fmt: skip
    try:
        _wait_for_rows(tmp_path, "h.csv", 4000)  # a few seconds of rows
        serve.kill()
        time.sleep(3.0)  # longer than the old client's whole reconnect budget
        serve.start()
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"\nstream over a controller restart: {stdout.strip()} / {stderr.strip()}")
    assert proc.returncode == 0, stderr
    assert len(stderr.splitlines()) <= 1  # one warning: the link dropped and came back
    summary = json.loads(stdout)
    assert summary["reconnects"] == 1
    (gap,) = summary["gaps"]
    table = read_heading_csv(out)
    assert summary["received"] == len(table)
    # the gap is counted at the configured rate: it covers the controller's 3 s downtime
    assert gap["lost"] >= 3.0 * RATE_HZ
    assert gap["lost"] == round((gap["end_s"] - gap["start_s"]) * RATE_HZ)
    assert summary["lost"] == gap["lost"]
    # the gap's line stands where it happened, between the rows before and after it
    ((index, line),) = _gap_lines(out)
    assert line == (
        f"# gap: start_s={gap['start_s']:.6f} end_s={gap['end_s']:.6f} lost={gap['lost']}"
    )
    rows = out.read_text().splitlines()
    before, after = float(rows[index - 1].split(",")[0]), float(rows[index + 1].split(",")[0])
    assert before < gap["start_s"] and after == pytest.approx(gap["end_s"], abs=1e-6)
    assert np.all(np.diff(table.t_s) > 0)
    # what arrived plus what the gap lost is the stream's whole span
    span = round((table.t_s[-1] - table.t_s[0]) * RATE_HZ) + 1
    assert abs(len(table) + summary["lost"] - span) <= 2


def test_a_link_that_never_comes_back_is_exit_1_with_the_data_kept(
    serve: Serve, tmp_path: Path
) -> None:
    out = tmp_path / "h.csv"
    proc = _stream("--hci", serve.moniker, "--rate", RATE_HZ, "--duration", 10, "--out", out)
    try:
        _wait_for_rows(tmp_path, "h.csv", 2000)
        serve.kill()
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"\nstream, controller gone for good: {stderr.strip()}")
    assert proc.returncode == 1
    (line,) = stderr.splitlines()
    assert "did not come back" in line and str(out) in line
    assert stdout.strip()  # the summary is still printed
    table = read_heading_csv(out)
    assert len(table) > 20
    gaps = _gap_lines(out)
    assert len(gaps) == 1 and gaps[0][0] == len(out.read_text().splitlines()) - 1
    assert list(tmp_path.iterdir()) == [out]  # no temporary file left


@pytest.mark.parametrize(
    ("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)]
)
def test_a_signal_keeps_what_was_received(tmp_path: Path, sig: signal.Signals, status: int) -> None:
    out = tmp_path / "h.csv"
    proc = _stream("--sim", "--rate", RATE_HZ, "--duration", 60, "--out", out, "--json")
    try:
        _wait_for_rows(tmp_path, "h.csv", 3000)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"\n{sig.name}: status {proc.returncode}, {stderr.strip()}")
    assert proc.returncode == status
    (line,) = stderr.splitlines()
    assert line.startswith(f"compass-studio: stopped by {sig.name}: ")
    summary = json.loads(stdout)
    table = read_heading_csv(out)
    assert len(table) == summary["received"] > 20
    last = out.read_text().splitlines()[-1]
    assert last == f"# stopped: {sig.name} at t_s={table.t_s[-1]:.6f}"
    assert list(tmp_path.iterdir()) == [out]


def test_a_signal_before_anything_arrived_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "h.csv"
    # no unit at that address: the stream is still looking for it when the signal comes
    proc = _stream("--sim", "--address", "11:22:33:44:55:66", "--timeout", "30",
                   "--rate", RATE_HZ, "--out", out)  # fmt: skip
    try:
        time.sleep(4.0)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143
    (line,) = stderr.splitlines()
    assert "stopped by SIGTERM" in line and "nothing written" in line
    assert list(tmp_path.iterdir()) == []


async def test_a_disconnect_during_the_status_read_never_ends_the_stream(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The in-flight status read of a link that drops raises CancelledError (not an Exception):
    the stream goes on and the recording is written."""
    import asyncio

    from compass_studio.device.link import LinkSpec
    from compass_studio.device.session import StreamSession
    from compass_studio.jobs.stream import StreamOptions, run_stream

    real_read = StreamSession.read_status
    calls = 0

    async def read_status(self: StreamSession) -> object:
        nonlocal calls
        calls += 1
        if calls in (2, 3):  # the periodic reads, as a dropped link cancels them
            raise asyncio.CancelledError
        return await real_read(self)

    monkeypatch.setattr(StreamSession, "read_status", read_status)
    out = tmp_path / "h.csv"
    summary = await run_stream(
        LinkSpec(sim=True),
        StreamOptions(
            address=None, rate_hz=RATE_HZ, filter_on=True, accel="off", mode="heading",
            tilt="accel", duration_s=3.5, timeout_s=10.0, out=out,
        ),
    )  # fmt: skip
    assert calls >= 4
    assert summary.rows_written == len(read_heading_csv(out)) > 100


def test_an_inspection_whose_link_never_comes_back_prints_what_arrived_and_exits_1(
    serve: Serve,
) -> None:
    proc = subprocess.Popen(
        [console_script(), "inspect", "--hci", serve.moniker, "--duration", "12", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(7.0)  # connected and streaming (a few seconds of samples)
        serve.kill()
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr
    # one error line; a status read the link's loss cut off may log its warning before it
    lines = [line for line in stderr.splitlines() if not line.startswith("WARNING ")]
    assert len(lines) == 1, stderr
    assert "did not come back" in lines[0] or "had not come back" in lines[0], lines[0]
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["samples"] > 20 and summary["verdict"] in ("clean", "flagged")
