"""The `compass-studio` command line: scan, stream, calibrate, replay, records, inspect; no
subcommand opens the GUI.

Owns argument parsing (the README's command lines are a public contract), turning arguments
into the jobs' options (`compass_studio.jobs`), printing their summaries (human text, or one
JSON object on stdout with `--json`) and exit statuses: 0 ok, 1 a job failed (`JobFailed`: no
unit, the link never came back, a record not stored, a refused write), 2 bad input (`BadInput`,
and every argparse error), each reported as ONE line on stderr; 128 + the signal's number when
SIGINT, SIGTERM or SIGHUP stopped a stream (its data kept). Jobs that talk BLE run on one
asyncio loop created here with `asyncio.run` for the lifetime of the command; the stream's
signal handlers are installed on it. Status and diagnostics go to stderr through `logging`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import signal
import sys
from collections.abc import Callable, Coroutine, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from compass_studio.jobs.common import NO_BLUETOOTH_STACK, check_duration, link_spec
from compass_studio.jobs.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, BadInput, JobError
from protocol.control import TILT_MODE_NAMES, default_tilt
from protocol.gatt import RATE_MAX_HZ, RATE_MIN_HZ, REFRESH_DEFAULT_HZ, REFRESH_MAX_HZ

if TYPE_CHECKING:
    from compass_studio.device.link import LinkSpec
    from compass_studio.jobs.calibrate import CalibrateSummary
    from compass_studio.jobs.stream import StreamOptions, StreamSummary

__all__ = ["NO_BLUETOOTH_STACK", "build_parser", "main"]

log = logging.getLogger("compass_studio")

#: Loggers kept to errors unless -v.
QUIET_LOGGERS = ("compass_studio.device.session", "firmware_sim", "bumble")
#: The signals that stop a stream with its data kept (exit status 128 + the number).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class OneLineParser(argparse.ArgumentParser):
    """argparse with every error as one line `compass-studio: error: ...` and exit status 2
    (no usage block: `--help` shows it)."""

    def error(self, message: str) -> NoReturn:
        prog = self.prog if self.prog.startswith("compass-studio") else "compass-studio"
        command = prog.removeprefix("compass-studio").strip()
        where = f"{command}: " if command else ""
        _fail(f"{where}{' '.join(message.split())} (see --help)", EXIT_BAD_INPUT)


# --------------------------------------------------------------------------------------------
# argument parsing


def _on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"expected on or off, not {text!r}")
    return text == "on"


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number: {text!r}")
    return value


def _seconds(text: str) -> float:
    """A duration or timeout: positive, finite, at most a week."""
    value = _positive_float(text)
    try:
        return check_duration("", value)
    except BadInput:
        raise argparse.ArgumentTypeError(f"at most a week (604800 s): {text!r}") from None


def _serial(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a serial number: {text!r}") from None
    if not 0 <= value <= 0xFFFFFFFF:
        raise argparse.ArgumentTypeError(f"serial out of range (0..0xFFFFFFFF): {text!r}")
    return value


def _refresh_hz(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number of Hz: {text!r}") from None
    if not 0 <= value <= REFRESH_MAX_HZ:
        raise argparse.ArgumentTypeError(f"0-{REFRESH_MAX_HZ} Hz (0: off), not {text!r}")
    return value


def _location(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, not {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"LAT,LON out of range: {text!r}")
    return lat, lon


def _add_link_options(parser: argparse.ArgumentParser, *, with_input: bool = False) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--sim", action="store_true", help="use the emulated unit, in-process (no radio needed)"
    )
    group.add_argument(
        "--hci",
        metavar="MONIKER",
        help="a Bumble HCI transport, e.g. tcp-client:127.0.0.1:PORT",
    )
    if with_input:
        group.add_argument(
            "--input", metavar="RECORDING.csv", type=Path, help="a raw sensor recording"
        )
    sim = parser.add_argument_group("emulated unit (--sim)")
    sim.add_argument("--scenario", metavar="NAME", help="the emulated unit's motion")
    sim.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    sim.add_argument(
        "--hard-iron-step",
        metavar="UT@S",
        default=None,
        help="the emulated board's hard iron changes by UT uT at S s (e.g. 9@60)",
    )
    sim.add_argument(
        "--accel-errors",
        action="store_true",
        help="the emulated board's accelerometer has a seeded bias, scale and cross-axis error",
    )
    sim.add_argument(
        "--link-interval-ms",
        type=float,
        default=None,
        metavar="MS",
        help="timed link with this connection interval (7.5, 15 or 30); default: instant link",
    )


def _add_report_options(parser: argparse.ArgumentParser) -> None:
    report = parser.add_argument_group("QA report")
    report.add_argument(
        "--report", type=Path, metavar="R.pdf", help="write the QA report (and R.csv beside it)"
    )
    report.add_argument("--operator", metavar="NAME", help="who runs it (records, report)")
    report.add_argument("--station", metavar="NAME", help="this station's name (records, report)")
    report.add_argument("--note", default="", metavar="TEXT", help="report: a note")


def _units(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of units: {text!r}") from None
    if not 1 <= value <= 64:
        raise argparse.ArgumentTypeError(f"1-64 units: {text!r}")
    return value


def _add_tray_options(parser: argparse.ArgumentParser, *, labels: bool) -> None:
    """`--all` and what goes with it (a tray of units through one adapter)."""
    tray = parser.add_argument_group("a tray of units (--all)")
    tray.add_argument(
        "--all", action="store_true", help="every unit advertising the service, at once"
    )
    tray.add_argument(
        "--units", type=_units, metavar="K", help="with --sim --all: K emulated units (1-64)"
    )
    if labels:  # --station and --operator come with the report's options
        tray.add_argument("--batch", metavar="ID", help="the batch's name (default: its time)")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="compass-studio",
        description="Calibrate and stream Oloni BLE compasses. Without a command: open the GUI.",
    )
    parser.add_argument("--sim", action="store_true", help="GUI: offer the emulated unit")
    gui = parser.add_argument_group("GUI (no command)")
    gui.add_argument("--hci", metavar="MONIKER", help="GUI: a Bumble HCI transport")
    gui.add_argument("--scenario", metavar="NAME", help="GUI with --sim: the unit's motion")
    gui.add_argument("--seed", type=int, default=0, metavar="N", help="GUI with --sim: seed")
    gui.add_argument(
        "--hard-iron-step",
        metavar="UT@S",
        default=None,
        help="GUI with --sim: the board's hard iron changes by UT uT at S s",
    )
    gui.add_argument(
        "--accel-errors",
        action="store_true",
        help="GUI with --sim: the board's accelerometer has a seeded bias, scale and cross-axis "
        "error (for the IMU calibration tab)",
    )
    gui.add_argument("--link-interval-ms", type=float, default=None, metavar="MS")
    gui.add_argument(
        "--units",
        dest="gui_units",
        type=_units,
        default=None,
        metavar="K",
        help="GUI with --sim: K emulated units, for a batch (Unit, Run batch)",
    )
    gui.add_argument("--location", type=_location, metavar="LAT,LON", help="GUI: the site")
    gui.add_argument(
        "--connect", action="store_true", dest="auto_connect", help="GUI: connect at start-up"
    )
    gui.add_argument(
        "--soak", type=_positive_float, metavar="S", help="GUI: run the liveness soak for S s"
    )
    gui.add_argument("--rate", type=int, default=200, metavar="HZ", help="soak: rate (200)")
    gui.add_argument("--mode", choices=("heading", "raw"), default="raw", help="soak: streams")
    gui.add_argument(
        "--soak-write", action="store_true", help="soak: also write the calibration once"
    )
    gui.add_argument("--json", action="store_true", help="soak: figures as one JSON line")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log on stderr")
    parser.add_argument(
        "--version", action="store_true", help="print the version (studio, protocol, firmware ABI)"
    )
    parser.add_argument(
        "--install-desktop-entry",
        action="store_true",
        help="add the studio to the desktop's application menu (XDG desktop entry and icon)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    scan = sub.add_parser("scan", help="list units advertising the compass service")
    _add_link_options(scan)
    scan.add_argument("--timeout", type=_seconds, default=5.0, metavar="S")
    scan.add_argument("--json", action="store_true", help="one JSON object on stdout")

    stream = sub.add_parser("stream", help="stream from a unit and record it")
    _add_link_options(stream)
    stream.add_argument("--address", metavar="A", help="unit address (default: the first found)")
    stream.add_argument("--rate", type=int, required=True, metavar="HZ", help="1-200")
    stream.add_argument("--filter", type=_on_off, default=True, metavar="on|off")
    stream.add_argument("--accel", choices=("off", "mps2", "deg"), default="off")
    stream.add_argument("--mode", choices=("heading", "raw"), default="heading")
    stream.add_argument(
        "--tilt",
        choices=TILT_MODE_NAMES,
        default=default_tilt(gyro_has_data=True).label,
        help="unit's tilt source (default fused: every Oloni unit has a gyroscope)",
    )
    stream.add_argument(
        "--refresh",
        type=_refresh_hz,
        metavar="HZ",
        help=f"the unit's calibration-buffer refresh while its stream is off, 0-{REFRESH_MAX_HZ} "
        f"Hz, 0 off (default: leave the unit's setting, {REFRESH_DEFAULT_HZ} Hz at power-up)",
    )
    stream.add_argument("--duration", type=_seconds, default=10.0, metavar="S")
    stream.add_argument("--timeout", type=_seconds, default=10.0, metavar="S")
    stream.add_argument(
        "--out", type=Path, required=True, metavar="FILE.csv", help="with --all: a directory"
    )
    stream.add_argument(
        "--location", type=_location, metavar="LAT,LON", help="the site: adds true_heading_deg"
    )
    stream.add_argument("--json", action="store_true", help="summary as one JSON object")
    _add_tray_options(stream, labels=False)

    cal = sub.add_parser("calibrate", help="calibrate a unit (live) or a recording")
    _add_link_options(cal, with_input=True)
    cal.add_argument("--address", metavar="A", help="unit address (default: the first found)")
    cal.add_argument("--rate", type=int, default=50, metavar="HZ", help="live stream rate")
    cal.add_argument("--duration", type=_seconds, default=30.0, metavar="S")
    cal.add_argument("--timeout", type=_seconds, default=10.0, metavar="S")
    cal.add_argument("--location", type=_location, metavar="LAT,LON")
    cal.add_argument("--write", action="store_true", help="write to the unit, read back, commit")
    cal.add_argument(
        "--from",
        dest="from_file",
        type=Path,
        metavar="CAL.json",
        help="with --write: write this saved calibration file to the unit (no new fit)",
    )
    cal.add_argument("--out", type=Path, metavar="CAL.json", help="export the calibration")
    cal.add_argument("--records", metavar="URL", help="record store URL (default: local SQLite)")
    cal.add_argument("--json", action="store_true", help="one JSON object on stdout")
    _add_report_options(cal)
    _add_tray_options(cal, labels=True)
    cal.add_argument(
        "--sensor",
        choices=("mag", "accel", "gyro"),
        default="mag",
        help="which sensor to calibrate (default mag; accel and gyro from the still holds)",
    )

    insp = sub.add_parser("inspect", help="magnetic interference over a session (QA)")
    _add_link_options(insp, with_input=True)
    insp.add_argument("--address", metavar="A", help="unit address (default: the first found)")
    insp.add_argument("--rate", type=int, default=50, metavar="HZ", help="live stream rate")
    insp.add_argument("--duration", type=_seconds, default=30.0, metavar="S")
    insp.add_argument("--timeout", type=_seconds, default=10.0, metavar="S")
    insp.add_argument("--calibration", default="auto", metavar="auto|CAL.json")
    insp.add_argument("--location", type=_location, metavar="LAT,LON")
    insp.add_argument(
        "--csv",
        type=Path,
        metavar="R.csv",
        help="the segments, one row each; with --all: a directory (inspect-SERIAL.csv each)",
    )
    insp.add_argument("--json", action="store_true", help="one JSON object on stdout")
    _add_report_options(insp)  # with --all, --report names a directory (inspect-SERIAL.pdf)
    _add_tray_options(insp, labels=True)

    recs = sub.add_parser("records", help="list (or export) the stored calibration records")
    recs.add_argument("--records", metavar="URL", help="record store URL (default: local SQLite)")
    recs.add_argument("--serial", type=_serial, metavar="N", help="one unit only (0x.. or decimal)")
    recs.add_argument("--csv", type=Path, metavar="FILE.csv", help="export them as CSV (atomic)")
    recs.add_argument("--station", metavar="NAME", help="one station's records only")
    recs.add_argument("--operator", metavar="NAME", help="one operator's records only")
    recs.add_argument("--batch", metavar="ID", help="one batch's records only")
    recs.add_argument(
        "--pdf", type=Path, metavar="FILE.pdf", help="with --batch: the batch summary as a PDF"
    )
    recs.add_argument("--json", action="store_true", help="one JSON object on stdout")

    rep = sub.add_parser("replay", help="run a raw recording through the emulated firmware")
    rep.add_argument("input", type=Path, metavar="INPUT.csv")
    rep.add_argument("--out", type=Path, required=True, metavar="OUT.csv")
    rep.add_argument("--filter", type=_on_off, default=None, metavar="on|off")
    rep.add_argument(
        "--tilt",
        choices=TILT_MODE_NAMES,
        default=None,
        help="default: the recording's `# tilt:`, else fused when its gyro columns hold data, "
        "else accel",
    )
    rep.add_argument("--calibration", default="auto", metavar="auto|none|CAL.json")
    rep.add_argument("--rate", type=int, default=None, metavar="HZ", help="resample to HZ")
    rep.add_argument(
        "--location",
        type=_location,
        metavar="LAT,LON",
        help="the site (default: the recording's # location:): adds true_heading_deg",
    )
    return parser


# --------------------------------------------------------------------------------------------
# output helpers


def _emit_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")
    sys.stdout.flush()


def _json_number(value: float | None) -> float | None:
    """JSON has no NaN: unknown figures are null."""
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), 6)


def _fmt(value: float | None, spec: str = ".2f") -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return format(value, spec)


def _link(args: argparse.Namespace, default_scenario: str | None = None) -> LinkSpec:
    spec = link_spec(
        sim=bool(args.sim),
        hci=args.hci,
        scenario=args.scenario,
        seed=args.seed,
        link_interval_ms=args.link_interval_ms,
        default_scenario=default_scenario,
        hard_iron_step=args.hard_iron_step,
        accel_errors=bool(getattr(args, "accel_errors", False)),
    )
    units = getattr(args, "units", None)
    if units is not None:
        import dataclasses

        if not getattr(args, "all", False) or not args.sim:
            raise BadInput("--units needs --sim and --all")
        spec = dataclasses.replace(spec, units=units)
    return spec


def _check_tray(args: argparse.Namespace) -> None:
    """What `--all` excludes (one unit's options)."""
    if not args.all:
        if getattr(args, "batch", None) is not None:
            raise BadInput("--batch needs --all")
        for option in ("station", "operator"):  # a single unit's QA report names them too
            if getattr(args, option, None) is not None and getattr(args, "report", None) is None:
                raise BadInput(f"--{option} needs --all or --report")
        return
    if args.address is not None:
        raise BadInput("--all takes every unit: not --address")
    for option, what in (("input", "--input"), ("out", "--out")):
        if args.command == "calibrate" and getattr(args, option, None) is not None:
            raise BadInput(f"--all calibrates live units: not {what}")


# --------------------------------------------------------------------------------------------
# replay


def cmd_replay(args: argparse.Namespace) -> int:
    from compass_studio.jobs.replay import ReplayOptions, run_replay

    run_replay(
        ReplayOptions(
            input=args.input,
            out=args.out,
            filter_on=args.filter,
            tilt=args.tilt,
            calibration=args.calibration,
            rate_hz=args.rate,
            location=args.location,
        )
    )
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# scan / stream (BLE jobs, one asyncio loop)


def cmd_scan(args: argparse.Namespace) -> int:
    from compass_studio.jobs.scan import ScanOptions, run_scan

    summary = asyncio.run(run_scan(ScanOptions(link=_link(args), timeout_s=args.timeout)))
    units = summary.units
    if args.json:
        _emit_json(
            {"units": [{"name": u.name, "address": u.address, "rssi": u.rssi} for u in units]}
        )
    else:
        if not units:
            print("no units found")
        for u in units:
            rssi = "n/a" if u.rssi is None else f"{u.rssi} dBm"
            print(f"{u.name}\t{u.address}\tRSSI {rssi}")
    return EXIT_OK


async def _stream_with_signals(spec: LinkSpec, options: StreamOptions, stop: Any) -> Any:
    from compass_studio.jobs.stream import run_stream

    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    if task is not None:
        stop.attach(task)
    for sig in STOP_SIGNALS:
        loop.add_signal_handler(sig, stop.request, sig.name)
    try:
        return await run_stream(spec, options, stop)
    finally:
        for sig in STOP_SIGNALS:
            loop.remove_signal_handler(sig)


def _stream_options(
    args: argparse.Namespace, *, address: str | None, location: tuple[float, float] | None
) -> StreamOptions:
    """`stream`'s options for one unit (`address`), as parsed."""
    from compass_studio.jobs.stream import StreamOptions

    return StreamOptions(
        address=address,
        rate_hz=args.rate,
        filter_on=args.filter,
        accel=args.accel,
        mode=args.mode,
        tilt=args.tilt,
        duration_s=args.duration,
        timeout_s=args.timeout,
        out=args.out,
        location=location,
        refresh_hz=args.refresh,
    )


def cmd_stream(args: argparse.Namespace) -> int:
    from compass_studio.jobs.common import check_output
    from compass_studio.jobs.stream import LinkNeverCameBack, StopRequest

    if not RATE_MIN_HZ <= args.rate <= RATE_MAX_HZ:
        raise BadInput(f"--rate {args.rate}: the unit runs at {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz")
    _check_tray(args)
    if args.all:
        return cmd_stream_all(args)
    check_output(args.out, option="--out")
    spec = _link(args)
    options = _stream_options(args, address=args.address, location=args.location)
    stop = StopRequest()
    try:
        summary = asyncio.run(_stream_with_signals(spec, options, stop))
    except LinkNeverCameBack as exc:
        _print_stream(exc.summary, options, args.json)
        raise
    except asyncio.CancelledError:
        if stop.signal_name is None:
            raise
        _fail(
            f"stopped by {stop.signal_name} before anything arrived; nothing written",
            _status(stop.signal_name),
        )
    _print_stream(summary, options, args.json)
    if summary.stopped_by is not None:
        kept = (
            f"{summary.rows_written} rows kept in {options.out}"
            if summary.rows_written
            else "nothing received, nothing written"
        )
        _fail(f"stopped by {summary.stopped_by}: {kept}", _status(summary.stopped_by), prefix="")
    return EXIT_OK


async def _stream_all_with_signals(options: Any, stop: Any, as_json: bool) -> Any:
    from compass_studio.jobs.stream_all import run_stream_all

    loop = asyncio.get_running_loop()
    for sig in STOP_SIGNALS:
        loop.add_signal_handler(sig, stop.request, sig.name)
    try:
        return await run_stream_all(options, stop, on_unit=lambda u: _print_unit_stream(u, as_json))
    finally:
        for sig in STOP_SIGNALS:
            loop.remove_signal_handler(sig)


def cmd_stream_all(args: argparse.Namespace) -> int:
    """`stream --all`: a line per unit as it finishes, the tray's line last."""
    from compass_studio.jobs.stream import StopRequest
    from compass_studio.jobs.stream_all import StreamAllOptions
    from compass_studio.jobs.tray import NoUnitFinished

    spec = _link(args)
    options = StreamAllOptions(
        link=spec,
        stream=_stream_options(args, address=None, location=None),
        expected_units=spec.units if args.sim else None,
    )
    stop = StopRequest()
    summary = _run_tray(
        _stream_all_with_signals(options, stop, args.json),
        (NoUnitFinished,),
        _print_tray_streams,
        args.json,
    )
    if summary.stopped_by is not None:
        _fail(f"stopped by {summary.stopped_by}", _status(summary.stopped_by), prefix="")
    return EXIT_OK


def _print_unit_stream(result: Any, as_json: bool) -> None:
    from compass_studio.jobs.stream_all import unit_json

    _print_tray_unit(result, unit_json(result), as_json, lambda line: f"{line['out']}")


def _print_tray_streams(summary: Any, as_json: bool) -> None:
    from compass_studio.jobs.stream_all import batch_json

    _print_tray_line(
        batch_json(summary),
        as_json,
        "{units} units: received {received}, lost {lost}, {failed} failed",
    )


def _print_tray_unit(
    result: Any, line: dict[str, Any], as_json: bool, describe: Callable[[dict[str, Any]], str]
) -> None:
    """A tray job's unit as it finishes: its JSON line, or one tab-separated line (name,
    address, serial, `FAILED: why` or what `describe(line)` says, counts)."""
    if as_json:
        _emit_json(line)
        return
    text = f"FAILED: {result.error}" if result.error is not None else describe(line)
    serial = "-" if line["serial"] is None else f"0x{line['serial']:08X}"
    print(
        f"{result.name}\t{result.address}\t{serial}\t{text}\t"
        f"received {line['received']}, lost {line['lost']}",
        flush=True,
    )


def _print_tray_line(line: dict[str, Any], as_json: bool, template: str) -> None:
    """A tray job's last line: the JSON object, or `template` filled from it."""
    if as_json:
        _emit_json(line)
    else:
        print(template.format(**line), flush=True)


def _run_tray(
    job: Coroutine[Any, Any, Any],
    failures: tuple[type[Exception], ...],
    print_last: Callable[[Any, bool], None],
    as_json: bool,
) -> Any:
    """Run a tray job whose units print themselves as they finish, then its last line (also
    when it fails with a summary: the units reported so far stay reported)."""
    try:
        summary = asyncio.run(job)
    except failures as exc:
        print_last(getattr(exc, "summary"), as_json)  # noqa: B009 (every failure has one)
        raise
    print_last(summary, as_json)
    return summary


def _status(signal_name: str) -> int:
    return 128 + int(signal.Signals[signal_name])


def _print_stream(summary: StreamSummary, options: StreamOptions, as_json: bool) -> None:
    gaps = [
        {"start_s": _json_number(g.start_s), "end_s": _json_number(g.end_s), "lost": g.lost}
        for g in summary.gaps
    ]
    if as_json:
        _emit_json(
            {
                "received": summary.received,
                "lost": summary.lost,
                "rate_hz": _json_number(summary.rate_hz),
                "latency_ms_p50": _json_number(summary.latency_ms_p50),
                "latency_ms_p99": _json_number(summary.latency_ms_p99),
                "reconnects": summary.reconnects,
                "gaps": gaps,
            }
        )
        return
    if summary.rows_written == 0:
        return
    print(f"unit            {summary.unit_name} ({summary.address})")
    print(f"written         {options.out} ({summary.rows_written} rows, mode {options.mode})")
    print(f"received        {summary.received} samples")
    print(f"lost            {summary.lost} samples (by sequence numbers and gaps)")
    print(f"effective rate  {_fmt(summary.rate_hz)} Hz (asked {options.rate_hz} Hz)")
    measurable = "" if summary.latency_measurable else " (not measurable on this link)"
    print(
        f"latency         median {_fmt(summary.latency_ms_p50)} ms, "
        f"p99 {_fmt(summary.latency_ms_p99)} ms{measurable}"
    )
    print(f"reconnects      {summary.reconnects}")
    for g in summary.gaps:
        print(f"gap             t_s {g.start_s:.3f} to {g.end_s:.3f}: {g.lost} samples lost")


# --------------------------------------------------------------------------------------------
# calibrate


def cmd_calibrate(args: argparse.Namespace) -> int:
    if args.sensor != "mag":
        return cmd_calibrate_inertial(args)
    from compass_studio.jobs.calibrate import (
        DEFAULT_SIM_SCENARIO,
        CalibrateIncomplete,
        CalibrateOptions,
        run_calibrate,
    )

    if args.from_file is not None:
        return _calibrate_from_file(args)
    if args.input is not None and (
        args.scenario or args.link_interval_ms is not None or args.hard_iron_step is not None
    ):
        raise BadInput("--scenario, --hard-iron-step and --link-interval-ms need --sim")
    if args.input is not None and args.accel_errors:
        raise BadInput("--accel-errors needs --sim")
    _check_tray(args)
    if args.all:
        return cmd_calibrate_all(args)
    spec = None
    if args.input is None:
        spec = _link(args, default_scenario=DEFAULT_SIM_SCENARIO if args.sim else None)
    options = CalibrateOptions(
        link=spec,
        input=args.input,
        address=args.address,
        rate_hz=args.rate,
        duration_s=args.duration,
        timeout_s=args.timeout,
        location=args.location,
        write=bool(args.write),
        out=args.out,
        records_url=args.records,
        report_out=args.report,
        operator=args.operator,
        station=args.station,
        note=args.note,
    )
    try:
        summary = asyncio.run(run_calibrate(options))
    except CalibrateIncomplete as exc:
        _print_calibration(exc.summary, args.json)
        raise
    _print_calibration(summary, args.json)
    return EXIT_OK


def _calibrate_from_file(args: argparse.Namespace) -> int:
    """`calibrate --from CAL.json --write`: a saved calibration to a unit, confirmed."""
    from compass_studio.jobs.write_saved import (
        WriteNotConfirmed,
        WriteSavedOptions,
        load_saved,
        run_write_saved,
    )

    if not args.write:
        raise BadInput("--from CAL.json needs --write (it writes a saved calibration to a unit)")
    if args.input is not None:
        raise BadInput("--from CAL.json writes to a unit: give --sim, --hci or none, not --input")
    if args.out is not None or args.report is not None:
        raise BadInput("--from CAL.json writes that file's calibration: no --out or --report")
    load_saved(args.from_file)  # a bad file is bad input before anything connects
    options = WriteSavedOptions(
        link=_link(args),
        path=args.from_file,
        address=args.address,
        timeout_s=args.timeout,
        records_url=args.records,
    )
    try:
        summary = asyncio.run(run_write_saved(options))
    except WriteNotConfirmed as exc:
        _print_write_saved(exc.summary, args.json)
        raise
    _print_write_saved(summary, args.json)
    return EXIT_OK


def _print_write_saved(summary: Any, as_json: bool) -> None:
    from compass_studio.jobs.write_saved import summary_json

    if as_json:
        _emit_json(summary_json(summary))
        return
    cal = summary.calibration
    serial = "-" if summary.serial is None else f"0x{summary.serial:08X}"
    v = cal.offset_ut
    lines = [
        f"source          {summary.source} (model {int(cal.model)}, "
        f"created {cal.created.isoformat(timespec='seconds')})",
        f"unit            {serial}, firmware {summary.firmware or '-'}",
        f"verdict         {str(cal.quality.get('verdict') or '-').upper()} (as saved)",
        f"hard iron V     {v[0]:.3f} {v[1]:.3f} {v[2]:.3f} uT",
        f"field           {cal.field_ut:.2f} uT, fit error {cal.fit_error_pct:.2f} %",
    ]
    if summary.refused:
        lines.append(f"refused         {summary.refused}")
    for name, ok, message in summary.write_steps:
        lines.append(f"write-back      {name}: {'ok' if ok else 'FAILED'}: {message}")
    lines.append(f"written         {'yes' if summary.written else 'no'}")
    if summary.record_id is not None:
        lines.append(f"record          #{summary.record_id}")
    sys.stdout.write("\n".join(lines) + "\n")
    sys.stdout.flush()


def cmd_calibrate_all(args: argparse.Namespace) -> int:
    """`calibrate --all`: a line per unit as it finishes, the batch's line last."""
    from compass_studio.jobs.calibrate import DEFAULT_SIM_SCENARIO
    from compass_studio.jobs.calibrate_all import (
        CalibrateAllOptions,
        NoUnitFinished,
        RecordsNotStored,
        run_calibrate_all,
    )

    spec = _link(args, default_scenario=DEFAULT_SIM_SCENARIO if args.sim else None)
    options = CalibrateAllOptions(
        link=spec,
        expected_units=spec.units if args.sim else None,
        rate_hz=args.rate,
        duration_s=args.duration,
        timeout_s=args.timeout,
        location=args.location,
        write=bool(args.write),
        records_url=args.records,
        station=args.station,
        operator=args.operator,
        batch=args.batch,
    )
    _run_tray(
        run_calibrate_all(options, on_unit=lambda r: _print_unit(r, args.json)),
        (NoUnitFinished, RecordsNotStored),
        _print_batch,
        args.json,
    )
    return EXIT_OK


def _print_unit(result: Any, as_json: bool) -> None:
    from compass_studio.jobs.calibrate_all import unit_json

    def describe(line: dict[str, Any]) -> str:
        written = "written" if line["written"] else "not written"
        return (
            f"{line['verdict']}, heading error {_fmt(line['predicted_heading_error_deg'])} deg, "
            f"{written}"
        )

    _print_tray_unit(result, unit_json(result), as_json, describe)


def _print_batch(summary: Any, as_json: bool) -> None:
    from compass_studio.jobs.calibrate_all import batch_json

    _print_tray_line(
        batch_json(summary),
        as_json,
        "batch {batch}: {units} units, {good} good, {acceptable} acceptable, {poor} poor, "
        "{refused} refused, {written} written, {failed} failed",
    )


def _print_calibration(summary: CalibrateSummary, as_json: bool) -> None:
    from compass_studio.jobs.calibrate import summary_json

    if as_json:
        _emit_json(summary_json(summary))
        return
    sys.stdout.write("\n".join(_calibration_lines(summary)) + "\n")
    sys.stdout.flush()


def _calibration_lines(summary: CalibrateSummary) -> list[str]:
    report = summary.report
    f = report.figures
    fit = report.fit
    lines = [
        f"source          {summary.source} ({summary.samples} samples, {f.sample_count} kept)",
        f"verdict         {report.verdict.value.upper()}",
        f"model           {int(fit.model) if fit else '-'} parameters (Bc = W^-1 (Br - V))",
        f"heading error   {_fmt(f.predicted_heading_error_deg)} deg worst, "
        f"{_fmt(f.predicted_heading_rms_deg)} deg RMS (predicted, 95 %)",
        f"fit error       {_fmt(f.fit_error_pct)} %",
        f"RMS residual    {_fmt(f.rms_residual_ut, '.3f')} uT",
        f"gaps            {_fmt(f.gaps_pct, '.1f')} %",
        f"variance        {_fmt(f.variance_pct)} %",
        f"wobble          {_fmt(f.wobble_pct)} %",
        f"field           {_fmt(f.field_ut)} uT"
        + (f" (expected {_fmt(f.expected_field_ut)} uT)" if f.expected_field_ut else ""),
        f"dip             {_fmt(f.dip_deg, '.1f')} deg"
        + (
            f" (expected {_fmt(f.expected_inclination_deg, '.1f')} deg)"
            if f.expected_inclination_deg
            else ""
        ),
        f"saturated       {_fmt(100 * f.saturated_fraction, '.1f')} % of samples"
        + (f" (axes {', '.join(f.saturated_axes)})" if f.saturated_axes else ""),
    ]
    if fit is not None:
        v = fit.offset_ut
        lines.append(f"hard iron V     {v[0]:.3f} {v[1]:.3f} {v[2]:.3f} uT")
        for i, row in enumerate(fit.soft_iron_inverse):
            label = "soft iron W^-1 " if i == 0 else "               "
            lines.append(f"{label} {row[0]:.6f} {row[1]:.6f} {row[2]:.6f}")
    for reason in report.reasons:
        lines.append(f"reason          {reason.message}")
        if reason.hint:
            lines.append(f"  hint          {reason.hint}")
    for name, ok, message in summary.write_steps:
        lines.append(f"write-back      {name}: {'ok' if ok else 'FAILED'}: {message}")
    if summary.write_asked:
        lines.append(f"written         {'yes' if summary.written else 'no'}")
    if summary.exported:
        lines.append(f"exported        {summary.exported}")
    if summary.record_id is not None:
        lines.append(f"record          #{summary.record_id}")
    if summary.qa_report is not None:
        csv_path = summary.qa_report.with_suffix(".csv")
        lines.append(f"QA report       {summary.qa_report} (and {csv_path})")
    return lines


def cmd_calibrate_inertial(args: argparse.Namespace) -> int:
    """`calibrate --sensor accel|gyro`: the still holds of a stream or a recording."""
    from compass_studio.jobs.calibrate_inertial import (
        DEFAULT_SIM_SCENARIO,
        InertialIncomplete,
        InertialOptions,
        run_calibrate_inertial,
        summary_json,
    )

    if args.input is not None and (args.scenario or args.link_interval_ms is not None):
        raise BadInput("--scenario and --link-interval-ms need --sim")
    if args.input is not None and args.accel_errors:
        raise BadInput("--accel-errors needs --sim")
    spec = None
    if args.input is None:
        spec = _link(args, default_scenario=DEFAULT_SIM_SCENARIO if args.sim else None)
    options = InertialOptions(
        sensor=args.sensor,
        link=spec,
        input=args.input,
        address=args.address,
        rate_hz=args.rate,
        duration_s=args.duration,
        timeout_s=args.timeout,
        location=args.location,
        write=bool(args.write),
        out=args.out,
        records_url=args.records,
    )
    try:
        summary = asyncio.run(run_calibrate_inertial(options))
    except InertialIncomplete as exc:
        summary = exc.summary
        _print_inertial(summary, summary_json(summary), args.json)
        raise
    _print_inertial(summary, summary_json(summary), args.json)
    return EXIT_OK


def _print_inertial(summary: Any, figures: dict[str, Any], as_json: bool) -> None:
    if as_json:
        _emit_json(figures)
        return
    lines = [
        f"source          {summary.source} ({summary.samples} samples)",
        f"sensor          {summary.sensor}",
        f"verdict         {figures['verdict'].upper()}",
    ]
    for key, value in figures.items():
        if key not in ("verdict", "written"):
            lines.append(f"{key:<15} {value}")
    lines += [f"reason          {reason}" for reason in summary.reasons]
    for name, ok, message in summary.write_steps:
        lines.append(f"write-back      {name}: {'ok' if ok else 'FAILED'}: {message}")
    if summary.write_asked:
        lines.append(f"written         {'yes' if summary.written else 'no'}")
    if summary.exported:
        lines.append(f"exported        {summary.exported}")
    if summary.record_id is not None:
        lines.append(f"record          #{summary.record_id}")
    sys.stdout.write("\n".join(lines) + "\n")
    sys.stdout.flush()


# --------------------------------------------------------------------------------------------
# inspect


def cmd_inspect(args: argparse.Namespace) -> int:
    from compass_studio.jobs.inspect import InspectionIncomplete, InspectOptions, run_inspect

    if args.all:
        return cmd_inspect_all(args)
    if args.batch is not None:
        raise BadInput("--batch needs --all")
    if args.units is not None:
        raise BadInput("--units needs --sim and --all")
    if args.input is not None and (args.scenario or args.link_interval_ms is not None):
        raise BadInput("--scenario and --link-interval-ms need --sim")
    if args.input is not None and args.accel_errors:
        raise BadInput("--accel-errors needs --sim")
    options = InspectOptions(
        link=None if args.input is not None else _link(args),
        input=args.input,
        address=args.address,
        calibration=args.calibration,
        duration_s=args.duration,
        rate_hz=args.rate,
        timeout_s=args.timeout,
        location=args.location,
        csv_out=args.csv,
        report_out=args.report,
        operator=args.operator,
        station=args.station,
        note=args.note,
    )
    try:
        summary = asyncio.run(run_inspect(options))
    except InspectionIncomplete as exc:  # what arrived is printed, then exit 1
        _print_inspection(exc.summary, args.json)
        raise
    _print_inspection(summary, args.json)
    return EXIT_OK


def cmd_inspect_all(args: argparse.Namespace) -> int:
    """`inspect --all`: a line per unit as it finishes, the batch's line last."""
    from compass_studio.jobs.inspect import InspectOptions
    from compass_studio.jobs.inspect_all import (
        InspectAllOptions,
        NoUnitFinished,
        OutputsNotWritten,
        run_inspect_all,
    )

    _check_tray(args)
    spec = _link(args)
    options = InspectAllOptions(
        link=spec,
        inspect=InspectOptions(
            link=spec,
            input=args.input,
            calibration=args.calibration,
            duration_s=args.duration,
            rate_hz=args.rate,
            timeout_s=args.timeout,
            location=args.location,
            operator=args.operator,
            station=args.station,
            note=args.note,
        ),
        expected_units=spec.units if args.sim else None,
        csv_dir=args.csv,
        report_dir=args.report,
        batch=args.batch,
    )
    _run_tray(
        run_inspect_all(options, on_unit=lambda r: _print_unit_inspection(r, args.json)),
        (NoUnitFinished, OutputsNotWritten),
        _print_inspection_batch,
        args.json,
    )
    return EXIT_OK


def _print_unit_inspection(result: Any, as_json: bool) -> None:
    from compass_studio.jobs.inspect_all import unit_json

    def describe(line: dict[str, Any]) -> str:
        files = [f for f in (line["csv"], line["report"]) if f is not None]
        text = (
            f"{line['verdict']}, {len(line['segments'])} segments, "
            f"{_fmt(line['flagged_pct'], '.1f')} % of the time" + "".join(f", {f}" for f in files)
        )
        if result.output_error is not None:
            text += f", NOT WRITTEN: {result.output_error}"
        return text

    _print_tray_unit(result, unit_json(result), as_json, describe)


def _print_inspection_batch(summary: Any, as_json: bool) -> None:
    from compass_studio.jobs.inspect_all import batch_json

    _print_tray_line(
        batch_json(summary),
        as_json,
        "batch {batch}: {units} units, {flagged} flagged, {clean} clean, {failed} failed",
    )


def _print_inspection(summary: Any, as_json: bool) -> None:
    from compass_studio.jobs.inspect import summary_json

    if as_json:
        _emit_json(summary_json(summary))
        return
    wmm = ""
    if summary.expected_field_ut is not None:
        wmm = (
            f" (the model's {_fmt(summary.expected_field_ut)} uT, "
            f"{_fmt(summary.expected_dip_deg, '.1f')} deg, {summary.model_name})"
        )
    lines = [
        f"source          {summary.source} ({summary.samples} samples, {summary.duration_s:.1f} s)",
        f"calibration     {summary.calibration}",
        f"verdict         {summary.verdict.upper()} ({len(summary.segments)} segments, "
        f"{summary.flagged_pct:.1f} % of the time)",
        f"field           median {_fmt(summary.field_ut_median)} uT, "
        f"baseline {_fmt(summary.baseline_field_ut)} uT{wmm}",
        f"dip             median {_fmt(summary.dip_deg_median, '.1f')} deg, "
        f"baseline {_fmt(summary.baseline_dip_deg, '.1f')} deg",
    ]
    for seg in summary.segments:
        lines.append(
            f"segment         t_s {seg.start_s:.2f} to {seg.end_s:.2f}: {seg.kind.value}, "
            f"|B| off by {_fmt(seg.field_dev_ut_max)} uT, dip by "
            f"{_fmt(seg.dip_dev_deg_max, '.1f')} deg"
        )
    if summary.csv_out is not None:
        lines.append(f"segments csv    {summary.csv_out}")
    if summary.report is not None:
        lines.append(f"QA report       {summary.report} (and {summary.report.with_suffix('.csv')})")
    sys.stdout.write("\n".join(lines) + "\n")
    sys.stdout.flush()


# --------------------------------------------------------------------------------------------
# records


def _record_json(record: Any) -> dict[str, Any]:
    import dataclasses

    out: dict[str, Any] = {}
    for name, value in dataclasses.asdict(record).items():
        if isinstance(value, float):
            value = _json_number(value)
        elif isinstance(value, tuple):  # offset_ut, soft_iron_inverse
            value = json.loads(json.dumps(value))
        elif hasattr(value, "isoformat"):
            value = value.isoformat()
        out[name] = value
    return out


def cmd_records(args: argparse.Namespace) -> int:
    """List the stored calibrations newest first, or (`--csv`) export them (oldest first)."""
    from compass_studio.jobs.records import RecordsOptions, run_records

    summary = run_records(
        RecordsOptions(
            url=args.records,
            serial=args.serial,
            csv_out=args.csv,
            station=args.station,
            operator=args.operator,
            batch=args.batch,
            pdf_out=args.pdf,
        )
    )
    if summary.csv_out is not None or summary.pdf_out is not None:
        if args.json:
            line: dict[str, Any] = {}
            if summary.csv_out is not None:
                line.update({"exported": summary.exported, "csv": str(summary.csv_out)})
            if summary.pdf_out is not None:
                line.update({"pdf_units": summary.pdf_units, "pdf": str(summary.pdf_out)})
            _emit_json(line)
        else:
            if summary.csv_out is not None:
                print(f"exported {summary.exported} records to {summary.csv_out}")
            if summary.pdf_out is not None:
                print(f"batch summary of {summary.pdf_units} units in {summary.pdf_out}")
        return EXIT_OK
    records = summary.records
    if args.json:
        _emit_json({"records": [_record_json(r) for r in records]})
        return EXIT_OK
    if not records:
        print("no calibration records")
    for r in records:
        serial = "-" if r.serial is None else f"0x{r.serial:08X}"
        print(
            f"#{r.id}\t{r.created.isoformat(timespec='seconds')}\t{serial}\t"
            f"model {r.model}\t{r.verdict}\tfit error {_fmt(r.fit_error_pct)} %\t"
            f"field {_fmt(r.field_ut)} uT\t{'written' if r.written else 'not written'}"
        )
    return EXIT_OK


def cmd_gui(args: argparse.Namespace) -> int:
    soak = None
    if args.soak is not None:
        from compass_studio.gui.soak import SoakOptions

        if not RATE_MIN_HZ <= args.rate <= RATE_MAX_HZ:
            raise BadInput(
                f"--rate {args.rate}: the unit streams at {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz"
            )
        soak = SoakOptions(args.soak, rate_hz=args.rate, mode=args.mode, write=args.soak_write)
    from compass_studio.gui.app import run
    from compass_studio.gui.options import GuiOptions

    hard_iron_step = None
    if args.hard_iron_step is not None:
        from compass_studio.device.link import parse_sim_hard_iron_step

        if not args.sim:
            raise BadInput("--hard-iron-step needs --sim")
        try:
            hard_iron_step = parse_sim_hard_iron_step(args.hard_iron_step)
        except ValueError as exc:
            raise BadInput(f"--hard-iron-step {exc}") from exc
    units = getattr(args, "gui_units", None)
    if units is not None and not args.sim:
        raise BadInput("--units needs --sim (the emulated units of a batch)")
    if args.accel_errors and not args.sim:
        raise BadInput("--accel-errors needs --sim")
    options = GuiOptions(
        sim=bool(args.sim),
        hci=args.hci,
        scenario=args.scenario,
        seed=args.seed,
        hard_iron_step=hard_iron_step,
        accel_errors=bool(args.accel_errors),
        link_interval_ms=args.link_interval_ms,
        location=args.location,
        auto_connect=bool(args.auto_connect),
        units=units or 1,
    )
    return run(options, soak=soak, json_out=bool(args.json))


# --------------------------------------------------------------------------------------------


def _fail(message: str, status: int, *, prefix: str = "error: ") -> NoReturn:
    sys.stdout.flush()
    sys.stderr.write(f"compass-studio: {prefix}{' '.join(message.split())}\n")
    sys.stderr.flush()
    raise SystemExit(status)


class _Stopped(BaseException):
    """SIGTERM or SIGHUP outside a stream: unwinds like Ctrl-C, so no temporary file stays."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum: int, _frame: object) -> None:
    raise _Stopped(signum)


def _desktop(args: argparse.Namespace) -> int:
    from compass_studio.desktop import install_desktop_entry, version_line

    if args.version:
        sys.stdout.write(version_line() + "\n")
        return EXIT_OK
    try:
        entry, icon = install_desktop_entry()
    except OSError as exc:
        _fail(f"cannot write the desktop entry: {exc}", EXIT_FAILED)
    sys.stdout.write(f"desktop entry {entry}\nicon {icon}\n")
    return EXIT_OK


#: Thread counts of the linear-algebra libraries numpy and scipy load, unless the user set them:
#: the studio and its jobs solve small systems (10 parameters, hundreds of samples), where
#: OpenBLAS's worker threads only spin; unpinned on 2 cores the studio used 62-64 % of a core
#: at 200 Hz with them and 35-38 % without (the same soak). Read once, when numpy loads.
BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _one_blas_thread() -> None:
    """Before numpy is imported (nothing the parser needs imports it)."""
    for name, value in BLAS_THREADS.items():
        os.environ.setdefault(name, value)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script entry point."""
    _one_blas_thread()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version or args.install_desktop_entry:
        return _desktop(args)
    if args.command is not None:  # the GUI handles its own
        for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):  # no SIGHUP on Windows
            if sig is not None:
                signal.signal(sig, _raise_stopped)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.verbose == 0:
        # the session's and the transports' running commentary (each disconnect, each
        # reconnect try) is for -v; the jobs report what a user needs in one line
        for name in QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.ERROR)
    handlers = {
        "scan": cmd_scan,
        "stream": cmd_stream,
        "calibrate": cmd_calibrate,
        "replay": cmd_replay,
        "records": cmd_records,
        "inspect": cmd_inspect,
        None: cmd_gui,
    }
    try:
        return handlers[args.command](args)
    except JobError as exc:
        log.debug("%s", type(exc).__name__, exc_info=True)
        _fail(str(exc), exc.exit_code)
    except KeyboardInterrupt:
        _fail("stopped by SIGINT", 128 + int(signal.SIGINT), prefix="")
    except _Stopped as stopped:
        name = signal.Signals(stopped.signum).name
        _fail(f"stopped by {name}", 128 + stopped.signum, prefix="")
    except MemoryError:
        _fail("out of memory", EXIT_FAILED)


if __name__ == "__main__":
    raise SystemExit(main())
