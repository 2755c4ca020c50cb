"""`python -m firmware_sim serve`: emulated Oloni units behind a virtual HCI controller on TCP.

    python -m firmware_sim serve --hci tcp-server:127.0.0.1:PORT [--scenario NAME] [--seed N]
        [--hard-iron-step UT@S] [--accel-errors] [--units K] [--interval-ms MS]
        [--packets-per-event N] [--lose-notifications F] [--supervision-timeout-ms MS]
        [--nvm-dir DIR] [--side-channel FILE [--side-channel-max-bytes N]] [--exit-with-stdin] [-v]

Prints exactly one line on stdout, "listening on tcp-server:HOST:PORT" (with the real port when
PORT is 0), then serves until SIGINT/SIGTERM. Logs go to stderr. A studio joins with
`--hci tcp-client:HOST:PORT`. Units get serials 0x0A11, 0x0A12, ... and seeds N, N+1, ...
`--hard-iron-step UT@S`: each unit's board hard iron changes by UT uT at S seconds of its own
clock, along a direction drawn from its seed. `--accel-errors`: each unit's accelerometer has a
seeded bias, scale and cross-axis error (default: an ideal accelerometer). Each unit's NVM is
`--nvm-dir`/unit-SSSSSSSS.nvm (firmware_sim/device/nvm.py); a file there that cannot be used
gives an uncalibrated unit (one warning), never a failed start.

Start-up errors are ONE line on stderr, "python -m firmware_sim serve: error: ...", and exit
status 2 for bad input (an unknown or malformed option or value, an --nvm-dir or
--side-channel that is not a usable directory or file) or 1 when the emulator cannot run (the
port is in use or cannot be bound, an unexpected failure; `-v` adds the traceback).

`--side-channel FILE` (tests and benchmarks only; never over BLE) appends JSON lines: the
production time of every compass_data notification and the sensor control registers whenever a
unit starts or stops streaming (format: firmware_sim/side_channel.py). With
`--side-channel-max-bytes N` the log is kept bounded: once a segment reaches N bytes the next
one is opened (FILE.1, FILE.2, ...), so at most about 2 N bytes stay on disk. A studio starts
this command through `firmware_sim.hosting.start_emulator`, which also reads the side channel.

Runs one asyncio loop in the main thread (plus, on Windows with `--exit-with-stdin`, one
thread that only waits for standard input to close).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from firmware_sim.hosting import FIRST_SERIAL
from firmware_sim.radio.bumble_private import DEFAULT_SUPERVISION_TIMEOUT_S
from firmware_sim.radio.gatt_server import UnitLike
from firmware_sim.side_channel import SideChannel, control_registers, side_channel_segment

logger = logging.getLogger("firmware_sim.serve")

__all__ = ["FIRST_SERIAL", "SideChannel", "control_registers", "main", "side_channel_segment"]

PROG = "python -m firmware_sim serve"
EXIT_CANNOT_RUN = 1
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad input on the command line (exit 2, one line)."""


class CannotRun(Exception):
    """The emulator cannot run (exit 1, one line): the port is in use, ..."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (no usage block) and exit status 2."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m firmware_sim", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    serve = sub.add_parser("serve", help="serve emulated units behind a TCP HCI controller")
    serve.add_argument("--hci", required=True, help="tcp-server:HOST:PORT (PORT 0: pick one)")
    serve.add_argument("--scenario", default="static-flat", help="motion scenario of the units")
    serve.add_argument("--seed", type=int, default=0, help="seed of the first unit")
    serve.add_argument(
        "--hard-iron-step",
        default=None,
        metavar="UT@S",
        help="the board's hard iron changes by UT uT at S s (a seeded direction), e.g. 9@60",
    )
    serve.add_argument(
        "--accel-errors",
        action="store_true",
        help="give each board's accelerometer a seeded bias, scale and cross-axis error",
    )
    serve.add_argument("--units", type=int, default=1, help="number of units (K)")
    serve.add_argument(
        "--interval-ms",
        type=float,
        default=7.5,
        help="connection interval of the timed link (0: deliver at once)",
    )
    serve.add_argument(
        "--packets-per-event", type=int, default=6, help="link-layer packets per event"
    )
    serve.add_argument(
        "--lose-notifications",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="fault injection: lose this fraction (0..1) of every unit's notifications",
    )
    serve.add_argument(
        "--supervision-timeout-ms",
        type=float,
        default=DEFAULT_SUPERVISION_TIMEOUT_S * 1000.0,
        metavar="MS",
        help="a unit drops a central that stopped transmitting after this long (100-32000)",
    )
    serve.add_argument("--nvm-dir", type=Path, default=None, help="keep each unit's NVM here")
    serve.add_argument("--side-channel", type=Path, default=None, help="JSON-lines test log")
    serve.add_argument(
        "--side-channel-max-bytes",
        type=int,
        default=0,
        metavar="N",
        help="rotate the side channel at N bytes, keeping two segments (0: one growing file)",
    )
    serve.add_argument(
        "--exit-with-stdin",
        action="store_true",
        help="stop when standard input closes (the parent process is gone)",
    )
    serve.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


def check_arguments(args: argparse.Namespace) -> None:
    """Refuse bad input before anything starts (UsageError, one line)."""
    from firmware_sim.radio.virtual_radio import TCP_SERVER_PREFIX, parse_tcp_moniker
    from firmware_sim.world.scenarios import SCENARIOS

    try:
        _host, port = parse_tcp_moniker(args.hci, TCP_SERVER_PREFIX)
    except ValueError as exc:
        raise UsageError(f"--hci: {exc}") from exc
    if not 0 <= port <= 65535:
        raise UsageError(f"--hci: port {port} outside 0..65535")
    if args.scenario not in SCENARIOS:
        raise UsageError(f"--scenario: unknown {args.scenario!r}; one of {', '.join(SCENARIOS)}")
    if args.hard_iron_step is not None:
        from firmware_sim.world.board import parse_hard_iron_step

        try:
            args.hard_iron_step = parse_hard_iron_step(args.hard_iron_step)
        except ValueError as exc:
            raise UsageError(f"--hard-iron-step {exc}") from exc
    checks = [
        (1 <= args.units <= 0xFFFF, "--units must be within 1..65535"),
        (0 <= args.seed < 2**32, "--seed must be within 0..4294967295"),
        (
            args.interval_ms == 0 or 7.5 <= args.interval_ms <= 4000.0,
            "--interval-ms must be 0 (deliver at once) or within 7.5..4000 (Bluetooth's range)",
        ),
        (1 <= args.packets_per_event <= 64, "--packets-per-event must be within 1..64"),
        (0.0 <= args.lose_notifications <= 1.0, "--lose-notifications must be within 0..1"),
        (
            100.0 <= args.supervision_timeout_ms <= 32000.0,
            "--supervision-timeout-ms must be within 100..32000",
        ),
        (args.side_channel_max_bytes >= 0, "--side-channel-max-bytes must be >= 0"),
    ]
    for ok, message in checks:
        if not ok:  # also False for NaN
            raise UsageError(message)
    if args.nvm_dir is not None:
        _check_nvm_dir(args.nvm_dir)
    if args.side_channel is not None and args.side_channel.is_dir():
        raise UsageError(f"--side-channel {args.side_channel}: is a directory")


def _check_nvm_dir(nvm_dir: Path) -> None:
    if nvm_dir.exists() and not nvm_dir.is_dir():
        raise UsageError(f"--nvm-dir {nvm_dir}: not a directory")
    try:
        nvm_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--nvm-dir {nvm_dir}: cannot create it: {exc.strerror or exc}") from exc
    if not os.access(nvm_dir, os.W_OK | os.X_OK):
        raise UsageError(f"--nvm-dir {nvm_dir}: not writable")


def _make_units(args: argparse.Namespace) -> list[UnitLike]:
    from firmware_sim.device.batch import batch_units

    units: list[UnitLike] = list(
        batch_units(
            args.units,
            scenario=args.scenario,
            seed=args.seed,
            nvm_dir=args.nvm_dir,
            first_serial=FIRST_SERIAL,
            hard_iron_step=args.hard_iron_step,
            accel_errors=args.accel_errors,
        )
    )
    return units


async def serve(args: argparse.Namespace, ready: Callable[[str], None] | None = None) -> None:
    """Run the server until SIGINT/SIGTERM (or cancellation)."""
    from firmware_sim.radio.virtual_radio import serve_tcp

    units = _make_units(args)
    try:
        server = await serve_tcp(
            args.hci,
            units,
            interval_ms=args.interval_ms if args.interval_ms > 0 else None,
            packets_per_event=args.packets_per_event,
            seed=args.seed,
            supervision_timeout_s=args.supervision_timeout_ms / 1000.0,
        )
    except OSError as exc:
        raise CannotRun(f"--hci {args.hci}: cannot listen: {exc.strerror or exc}") from exc
    side: SideChannel | None = None
    try:
        if args.side_channel is not None:
            try:
                side = SideChannel(args.side_channel, args.side_channel_max_bytes)
            except OSError as exc:
                raise UsageError(
                    f"--side-channel {args.side_channel}: {exc.strerror or exc}"
                ) from exc
            for peripheral in server.peripherals:
                side.attach(peripheral)
        if args.lose_notifications > 0:
            for peripheral in server.peripherals:
                peripheral.faults.lose_notifications(args.lose_notifications)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        _stop_on_signals(loop, stop)
        if args.exit_with_stdin:
            _stop_at_stdin_eof(loop, stop)
        logger.info(
            "%d unit(s) (%s) on a %s link",
            len(units),
            ", ".join(u.name for u in units),
            f"{args.interval_ms:g} ms" if args.interval_ms > 0 else "immediate",
        )
        if ready is not None:
            ready(server.moniker)
        await stop.wait()
        logger.info("stopping")
    finally:
        await server.close()
        if side is not None:
            side.close()


def _stop_at_stdin_eof(loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> None:
    """Set `stop` when standard input reaches end of file: a parent that started us with a
    pipe on stdin died or closed it, so no emulator outlives the studio that spawned it."""
    fd = sys.stdin.fileno()

    def on_readable() -> None:
        if not os.read(fd, 4096):
            loop.remove_reader(fd)
            logger.info("standard input closed")
            stop.set()

    try:
        loop.add_reader(fd, on_readable)
    except NotImplementedError:  # Windows' event loops watch sockets only: a reader thread
        threading.Thread(target=_wait_for_eof, args=(fd, loop, stop), daemon=True).start()


def _wait_for_eof(fd: int, loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> None:
    """Reader thread (where the loop cannot watch stdin): block until EOF, then set `stop`."""
    with contextlib.suppress(OSError):
        while os.read(fd, 4096):
            pass
    logger.info("standard input closed")
    loop.call_soon_threadsafe(stop.set)


def _stop_on_signals(loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> None:
    """SIGINT/SIGTERM set `stop`: through the loop where it can (POSIX), else (Windows, whose
    event loops have no add_signal_handler) a plain handler that hands over to the loop."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except NotImplementedError:
            signal.signal(sig, lambda _sig, _frame: loop.call_soon_threadsafe(stop.set))


def _fail(message: str, code: int) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _build_parser().parse_args(argv)
        check_arguments(args)
    except UsageError as exc:
        return _fail(str(exc), EXIT_BAD_INPUT)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )

    def ready(moniker: str) -> None:
        print(f"listening on {moniker}", flush=True)  # the one line the caller parses

    try:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(serve(args, ready))
    except UsageError as exc:
        return _fail(str(exc), EXIT_BAD_INPUT)
    except CannotRun as exc:
        return _fail(str(exc), EXIT_CANNOT_RUN)
    except Exception as exc:  # one line, never a traceback (unless -v)
        if args.verbose:
            logger.exception("serve failed")
        return _fail(f"{type(exc).__name__}: {exc}", EXIT_CANNOT_RUN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
