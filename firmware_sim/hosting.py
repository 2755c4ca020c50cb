"""Hosting the emulated unit in its own process: `start_emulator(spec) -> EmulatorProcess`.

Owns how `python -m firmware_sim serve` is started and stopped for a studio: its command-line
flags, the one "listening on tcp-server:HOST:PORT" line it prints, its stderr (copied to this
module's `emulator` logger, warnings as warnings), its latency side channel (a rotated file in a
private temporary directory, read back with `side_channel.SideChannelReader`) and its end
(SIGTERM, then SIGKILL after `EmulatorSpec.stop_timeout_s`; `--exit-with-stdin` so that no
emulator outlives the process that started it). The caller learns only `EmulatorProcess`:
`.address` (the Bumble HCI moniker to join: "tcp-client:HOST:PORT"), `.side_channel`,
`.exit_status`, `.pid` and `stop()`. Runs on the caller's asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import signal
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from firmware_sim import FIRST_SERIAL
from firmware_sim.side_channel import SideChannelReader

log = logging.getLogger(__name__)
_emulator_log = logging.getLogger(f"{__name__}.emulator")

DEFAULT_SCENARIO = "static-flat"
#: The side channel is rotated at this size (two segments kept), so it stays bounded (it grows
#: about 9 MB an hour while streaming).
SIDE_CHANNEL_MAX_BYTES = 1 << 20
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 1.0  # serve stops in ~0.1 s; a stuck one is killed
_LISTENING = re.compile(r"listening on tcp-server:(?P<address>\S+:\d+)")


class EmulatorStartError(Exception):
    """The emulator process could not be started (the message says why)."""


@dataclass(frozen=True)
class EmulatorSpec:
    """One emulated unit (serial FIRST_SERIAL) in a serve process on a free local TCP port."""

    scenario: str = DEFAULT_SCENARIO
    seed: int = 0
    #: connection interval of the timed link; 0 delivers at once
    interval_ms: float = 0.0
    #: where the unit keeps its NVM (firmware_sim.device.nvm's file name); None: in memory
    nvm_dir: Path | None = None
    serial: int = FIRST_SERIAL
    #: (UT, S): the board's hard iron changes by UT uT at S s (`serve --hard-iron-step`)
    hard_iron_step: tuple[float, float] | None = None
    #: the boards' accelerometers have seeded errors (`serve --accel-errors`)
    accel_errors: bool = False
    #: how many units (`serve --units K`: serials from `serial` on, a tray)
    units: int = 1
    #: None: SIDE_CHANNEL_MAX_BYTES at start
    side_channel_max_bytes: int | None = None
    start_timeout_s: float = START_TIMEOUT_S
    stop_timeout_s: float | None = None  # None: STOP_TIMEOUT_S at stop


def serve_arguments(spec: EmulatorSpec, side_channel: Path) -> list[str]:
    """The `python -m firmware_sim serve` arguments for `spec` (after the interpreter)."""
    max_bytes = spec.side_channel_max_bytes
    args = [
        "-m", "firmware_sim", "serve", "--hci", "tcp-server:127.0.0.1:0",
        "--scenario", spec.scenario, "--seed", str(spec.seed),
        "--interval-ms", f"{spec.interval_ms:g}", "--side-channel", str(side_channel),
        "--side-channel-max-bytes",
        str(SIDE_CHANNEL_MAX_BYTES if max_bytes is None else max_bytes),
        "--exit-with-stdin",  # the pipe closes when we die: no orphaned emulator
    ]  # fmt: skip
    if spec.nvm_dir is not None:
        args += ["--nvm-dir", str(spec.nvm_dir)]
    if spec.hard_iron_step is not None:
        args += ["--hard-iron-step", f"{spec.hard_iron_step[0]!r}@{spec.hard_iron_step[1]!r}"]
    if spec.accel_errors:
        args.append("--accel-errors")
    if spec.units > 1:
        args += ["--units", str(spec.units)]
    return args


class EmulatorProcess:
    """A running serve process (see module docstring). `stop()` it; it is idempotent."""

    def __init__(
        self,
        process: asyncio.subprocess.Process,
        address: str,
        side_channel: SideChannelReader,
        workdir: tempfile.TemporaryDirectory[str],
        stderr_task: asyncio.Task[None],
        stop_timeout_s: float | None,
    ) -> None:
        self._process = process
        #: the Bumble HCI transport moniker a client joins: "tcp-client:HOST:PORT"
        self.address = address
        #: production times of the unit's compass_data packets (loop clock)
        self.side_channel = side_channel
        self._workdir = workdir
        self._stderr_task = stderr_task
        self._stop_timeout_s = stop_timeout_s

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def exit_status(self) -> int | None:
        """The process's exit status once it ended (negative: the signal), else None."""
        return self._process.returncode

    async def stop(self) -> None:
        """SIGTERM, SIGKILL if it does not exit in time; then its files are removed."""
        await stop_process(self._process, self._stop_timeout_s)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stderr_task, 1.0)
        self.side_channel.close()
        self._workdir.cleanup()


async def start_emulator(spec: EmulatorSpec) -> EmulatorProcess:
    """Start the serve process and wait until it listens (EmulatorStartError if it does not
    within `spec.start_timeout_s`; its log lines are in this module's `emulator` logger)."""
    if spec.serial != FIRST_SERIAL:
        raise EmulatorStartError(f"the emulator process serves serial 0x{FIRST_SERIAL:04X} only")
    workdir = tempfile.TemporaryDirectory(prefix="compass-emulator-")
    side = Path(workdir.name) / "side-channel.jsonl"
    args = serve_arguments(spec, side)
    try:
        process = await asyncio.create_subprocess_exec(
            sys.executable,
            *args,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
    except OSError as exc:
        workdir.cleanup()
        raise EmulatorStartError(f"the emulator process could not be started: {exc}") from exc
    assert process.stdout is not None and process.stderr is not None
    log.info("emulator process %d: %s", process.pid, " ".join(args))
    stderr_task = asyncio.get_running_loop().create_task(_log_stderr(process.stderr))
    emulator = EmulatorProcess(
        process, "", SideChannelReader(side, spec.serial), workdir, stderr_task, spec.stop_timeout_s
    )
    try:
        line = await asyncio.wait_for(process.stdout.readline(), spec.start_timeout_s)
    except TimeoutError:
        line = b""
    except BaseException:
        await emulator.stop()
        raise
    match = _LISTENING.fullmatch(line.decode(errors="replace").strip())
    if match is None:
        await emulator.stop()
        raise EmulatorStartError(
            f"the emulator process did not start (exit status {process.returncode}; "
            "its log is in the studio's log)"
        )
    emulator.address = f"tcp-client:{match['address']}"
    return emulator


async def _log_stderr(stream: asyncio.StreamReader) -> None:
    """Copy the emulator process's log lines (stderr) to our log, warnings as warnings."""
    while line := await stream.readline():
        text = line.decode(errors="replace").rstrip()
        level = logging.WARNING if (" WARNING " in text or " ERROR " in text) else logging.INFO
        _emulator_log.log(level, "%s", text)


async def stop_process(process: asyncio.subprocess.Process, timeout_s: float | None = None) -> None:
    """SIGTERM (the serve process shuts down cleanly), then SIGKILL if it does not exit
    within `timeout_s` (None: STOP_TIMEOUT_S)."""
    if process.returncode is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        process.send_signal(signal.SIGTERM)
    try:
        await asyncio.wait_for(process.wait(), STOP_TIMEOUT_S if timeout_s is None else timeout_s)
    except TimeoutError:
        log.warning("emulator process %d did not stop; killing it", process.pid)
        with contextlib.suppress(ProcessLookupError):
            process.kill()
        await process.wait()
    log.info("emulator process %d exited with %s", process.pid, process.returncode)
