"""The `compass-studio` command line: scan, stream, calibrate, replay, records; no subcommand opens
the GUI.

Owns argument parsing (the command lines of issue 6 are a public contract), exit statuses
(0 ok, 1 a job failed, e.g. no unit found or a refused calibration write, 2 bad input: an unusable
file or argument, reported as one line naming the file, line and problem) and the printed
output (human text, or one JSON object on stdout with `--json`). Jobs that talk BLE run on one
asyncio loop created here with `asyncio.run` for the lifetime of the command. Status and
diagnostics go to stderr through `logging`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
from collections.abc import Coroutine, Sequence
from pathlib import Path
from typing import Any, Literal, NoReturn, TypeVar

from protocol.gatt import RATE_MAX_HZ, RATE_MIN_HZ

log = logging.getLogger("compass_studio")

T = TypeVar("T")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad input: printed as one line `compass-studio: error: ...`, exit status 2."""


class JobFailed(Exception):
    """The job ran but did not succeed (no unit, link lost, write refused): exit status 1."""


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


def _serial(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a serial number: {text!r}") from None
    if not 0 <= value <= 0xFFFFFFFF:
        raise argparse.ArgumentTypeError(f"serial out of range (0..0xFFFFFFFF): {text!r}")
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
        "--link-interval-ms",
        type=float,
        default=None,
        metavar="MS",
        help="timed link with this connection interval (7.5, 15 or 30); default: instant link",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="compass-studio",
        description="Calibrate and stream Oloni BLE compasses. Without a command: open the GUI.",
    )
    parser.add_argument("--sim", action="store_true", help="GUI: offer the emulated unit")
    gui = parser.add_argument_group("GUI (no command)")
    gui.add_argument("--hci", metavar="MONIKER", help="GUI: a Bumble HCI transport")
    gui.add_argument("--scenario", metavar="NAME", help="GUI with --sim: the unit's motion")
    gui.add_argument("--seed", type=int, default=0, metavar="N", help="GUI with --sim: seed")
    gui.add_argument("--link-interval-ms", type=float, default=None, metavar="MS")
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
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    scan = sub.add_parser("scan", help="list units advertising the compass service")
    _add_link_options(scan)
    scan.add_argument("--timeout", type=_positive_float, default=5.0, metavar="S")
    scan.add_argument("--json", action="store_true", help="one JSON object on stdout")

    stream = sub.add_parser("stream", help="stream from a unit and record it")
    _add_link_options(stream)
    stream.add_argument("--address", metavar="A", help="unit address (default: the first found)")
    stream.add_argument("--rate", type=int, required=True, metavar="HZ", help="1-200")
    stream.add_argument("--filter", type=_on_off, default=True, metavar="on|off")
    stream.add_argument("--accel", choices=("off", "mps2", "deg"), default="off")
    stream.add_argument("--mode", choices=("heading", "raw"), default="heading")
    stream.add_argument(
        "--tilt", choices=("accel", "gyro"), default="accel", help="unit's tilt source"
    )
    stream.add_argument("--duration", type=_positive_float, default=10.0, metavar="S")
    stream.add_argument("--timeout", type=_positive_float, default=10.0, metavar="S")
    stream.add_argument("--out", type=Path, required=True, metavar="FILE.csv")
    stream.add_argument("--json", action="store_true", help="summary as one JSON object")

    cal = sub.add_parser("calibrate", help="calibrate a unit (live) or a recording")
    _add_link_options(cal, with_input=True)
    cal.add_argument("--address", metavar="A", help="unit address (default: the first found)")
    cal.add_argument("--rate", type=int, default=50, metavar="HZ", help="live stream rate")
    cal.add_argument("--duration", type=_positive_float, default=30.0, metavar="S")
    cal.add_argument("--timeout", type=_positive_float, default=10.0, metavar="S")
    cal.add_argument("--location", type=_location, metavar="LAT,LON")
    cal.add_argument("--write", action="store_true", help="write to the unit, read back, commit")
    cal.add_argument("--out", type=Path, metavar="CAL.json", help="export the calibration")
    cal.add_argument("--records", metavar="URL", help="record store URL (default: local SQLite)")
    cal.add_argument("--json", action="store_true", help="one JSON object on stdout")

    recs = sub.add_parser("records", help="list (or export) the stored calibration records")
    recs.add_argument("--records", metavar="URL", help="record store URL (default: local SQLite)")
    recs.add_argument("--serial", type=_serial, metavar="N", help="one unit only (0x.. or decimal)")
    recs.add_argument("--csv", type=Path, metavar="FILE.csv", help="export them as CSV (atomic)")
    recs.add_argument("--json", action="store_true", help="one JSON object on stdout")

    rep = sub.add_parser("replay", help="run a raw recording through the emulated firmware")
    rep.add_argument("input", type=Path, metavar="INPUT.csv")
    rep.add_argument("--out", type=Path, required=True, metavar="OUT.csv")
    rep.add_argument("--filter", type=_on_off, default=None, metavar="on|off")
    rep.add_argument("--tilt", choices=("accel", "gyro"), default=None)
    rep.add_argument("--calibration", default="auto", metavar="auto|none|CAL.json")
    rep.add_argument("--rate", type=int, default=None, metavar="HZ", help="resample to HZ")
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


# --------------------------------------------------------------------------------------------
# replay


def _load_calibration_choice(text: str) -> Any:
    from compass_studio.replay import StoredCalibration

    if text in ("auto", "none"):
        return text
    from compass_studio.calibration import calfile

    path = Path(text)
    try:
        cal = calfile.load(path)
    except FileNotFoundError:
        raise UsageError(f"{path}: file not found") from None
    except (ValueError, OSError) as exc:
        message = str(exc)
        raise UsageError(message if str(path) in message else f"{path}: {message}") from None
    return StoredCalibration.from_arrays(cal.offset_ut, cal.soft_iron_inverse)


def cmd_replay(args: argparse.Namespace) -> int:
    import time

    from compass_studio.recording import RecordingError, read_raw_recording, write_heading_csv
    from compass_studio.replay import ReplayError, replay

    start = time.perf_counter()
    try:
        recording = read_raw_recording(args.input)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    calibration = _load_calibration_choice(args.calibration)
    meta = recording.metadata
    filter_on = args.filter
    if filter_on is None:
        filter_on = meta.get("filter", "on").strip().lower() not in ("off", "0", "false")
    tilt: Literal["accel", "gyro"] = "accel"
    if (args.tilt or meta.get("tilt", "accel").strip()) == "gyro":
        tilt = "gyro"
    try:
        table = replay(
            recording, filter_on=filter_on, tilt=tilt, calibration=calibration, rate_hz=args.rate
        )
    except ReplayError as exc:
        raise UsageError(f"{args.input}: {exc}") from None
    unit_cal = meta.get("calibration", "").strip()
    if args.calibration == "auto" and unit_cal not in ("", "none", "unknown"):
        log.warning(
            "%s: the unit was already calibrated (%s) when the recording started; the replay "
            "starts uncalibrated, so its headings differ until its own calibration is ready",
            args.input,
            unit_cal,
        )
    metadata = {**table.metadata, "input": str(args.input)}
    write_heading_csv(args.out, table, metadata=metadata)
    log.info(
        "replayed %d samples from %s to %s in %.2f s",
        len(table),
        args.input,
        args.out,
        time.perf_counter() - start,
    )
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# scan / stream / calibrate (BLE jobs, one asyncio loop)


async def _run_job(job: Coroutine[Any, Any, T]) -> T:
    """Await a BLE job; link and session failures become JobFailed (exit status 1)."""
    from bleak.exc import BleakError

    from compass_studio.link import LinkError
    from compass_studio.session import SessionError

    try:
        return await job
    except (LinkError, SessionError, BleakError, TimeoutError) as exc:
        raise JobFailed(_explain(exc)) from exc


#: What the user is told when the OS stack cannot even be reached (Linux: no system D-Bus).
NO_BLUETOOTH_STACK = (
    "no Bluetooth stack: the system D-Bus/BlueZ is not running (no adapter?); "
    "use --sim for the emulated unit"
)


def _explain(exc: BaseException) -> str:
    """One line for a failed BLE job; a missing OS Bluetooth stack says what to do instead.

    On Linux bleak reaches BlueZ over the system D-Bus socket: when it is missing (or refuses)
    the link's error carries the bare OSError ("No such file or directory"). Bumble HCI links
    wrap their OSErrors in BleakError, so only the OS stack ends up here.
    """
    text = str(exc) or type(exc).__name__
    cause = exc.__cause__
    if sys.platform.startswith("linux") and isinstance(
        cause, FileNotFoundError | ConnectionRefusedError
    ):
        return f"{NO_BLUETOOTH_STACK} ({text})"
    return text


def _link_spec(args: argparse.Namespace) -> Any:
    from compass_studio.link import LinkSpec

    if args.link_interval_ms is not None and not args.sim:
        raise UsageError("--link-interval-ms needs --sim")
    if args.scenario is not None and not args.sim:
        raise UsageError("--scenario needs --sim")
    return LinkSpec(
        sim=bool(args.sim),
        hci=args.hci,
        scenario=args.scenario,
        seed=args.seed,
        link_interval_ms=args.link_interval_ms,
    )


def cmd_scan(args: argparse.Namespace) -> int:
    from compass_studio.link import open_link

    spec = _link_spec(args)

    async def run() -> list[Any]:
        async with open_link(spec) as link:
            return await link.scan(timeout_s=args.timeout)

    units = asyncio.run(_run_job(run()))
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


def cmd_stream(args: argparse.Namespace) -> int:
    from compass_studio.streamjob import StreamOptions, run_stream
    from protocol.gatt import RATE_MAX_HZ, RATE_MIN_HZ

    if not RATE_MIN_HZ <= args.rate <= RATE_MAX_HZ:
        raise UsageError(f"--rate {args.rate}: the unit runs at {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz")
    parent = args.out.parent
    if str(parent) and not parent.is_dir():
        raise UsageError(f"{args.out}: directory {parent} does not exist")
    options = StreamOptions(
        address=args.address,
        rate_hz=args.rate,
        filter_on=args.filter,
        accel=args.accel,
        mode=args.mode,
        tilt=args.tilt,
        duration_s=args.duration,
        timeout_s=args.timeout,
        out=args.out,
    )
    summary = asyncio.run(_run_job(run_stream(_link_spec(args), options)))
    figures = {
        "received": summary.received,
        "lost": summary.lost,
        "rate_hz": _json_number(summary.rate_hz),
        "latency_ms_p50": _json_number(summary.latency_ms_p50),
        "latency_ms_p99": _json_number(summary.latency_ms_p99),
        "reconnects": summary.reconnects,
    }
    if args.json:
        _emit_json(figures)
    else:
        print(f"unit            {summary.unit_name} ({summary.address})")
        print(f"written         {args.out} ({summary.rows_written} rows, mode {args.mode})")
        print(f"received        {summary.received} samples")
        print(f"lost            {summary.lost} samples (by sequence numbers)")
        print(f"effective rate  {_fmt(summary.rate_hz)} Hz (asked {args.rate} Hz)")
        measurable = "" if summary.latency_measurable else " (not measurable on this link)"
        print(
            f"latency         median {_fmt(summary.latency_ms_p50)} ms, "
            f"p99 {_fmt(summary.latency_ms_p99)} ms{measurable}"
        )
        print(f"reconnects      {summary.reconnects}")
    return EXIT_OK


def cmd_calibrate(args: argparse.Namespace) -> int:
    from compass_studio.calibrate_job import CalibrateFailed, CalibrateUsageError, run_calibrate

    try:
        return run_calibrate(args)
    except CalibrateUsageError as exc:
        raise UsageError(str(exc)) from None
    except CalibrateFailed as exc:
        raise JobFailed(str(exc)) from None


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
    import sqlalchemy.exc

    from compass_studio.calibration.records import RecordStore

    if args.csv is not None and str(args.csv.parent) and not args.csv.parent.is_dir():
        raise UsageError(f"{args.csv}: directory {args.csv.parent} does not exist")
    try:
        store = RecordStore(args.records)
    except sqlalchemy.exc.ArgumentError as exc:
        raise UsageError(f"--records {args.records}: not a database URL ({exc})") from None
    except (sqlalchemy.exc.SQLAlchemyError, ImportError, OSError) as exc:
        raise JobFailed(f"record store {args.records or 'default'}: {exc}") from None
    with store:
        try:
            if args.csv is not None:
                count = store.export_csv(args.csv, serial=args.serial)
            else:
                records = store.list(serial=args.serial)
        except sqlalchemy.exc.SQLAlchemyError as exc:
            raise JobFailed(f"record store {store.url}: {exc}") from None
    if args.csv is not None:
        if args.json:
            _emit_json({"exported": count, "csv": str(args.csv)})
        else:
            print(f"exported {count} records to {args.csv}")
        return EXIT_OK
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
    import importlib

    try:
        gui = importlib.import_module("compass_studio.gui")
    except ModuleNotFoundError as exc:
        if exc.name != "compass_studio.gui":
            raise
        sys.stderr.write(
            "compass-studio: the GUI is not installed in this build yet; "
            "use a command: compass-studio {scan,stream,calibrate,replay,records} --help\n"
        )
        return EXIT_FAILED
    soak = None
    if args.soak is not None:
        from compass_studio.gui.soak import SoakOptions

        if not RATE_MIN_HZ <= args.rate <= RATE_MAX_HZ:
            raise UsageError(
                f"--rate {args.rate}: the unit streams at {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz"
            )
        soak = SoakOptions(args.soak, rate_hz=args.rate, mode=args.mode, write=args.soak_write)
    result: int = gui.main(
        soak=soak,
        json_out=bool(args.json),
        sim=bool(args.sim),
        hci=args.hci,
        scenario=args.scenario,
        seed=args.seed,
        link_interval_ms=args.link_interval_ms,
        location=args.location,
        auto_connect=bool(args.auto_connect),
    )
    return result


# --------------------------------------------------------------------------------------------


def _fail(message: str, status: int) -> NoReturn:
    sys.stderr.write(f"compass-studio: error: {message}\n")
    raise SystemExit(status)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script entry point."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    handlers = {
        "scan": cmd_scan,
        "stream": cmd_stream,
        "calibrate": cmd_calibrate,
        "replay": cmd_replay,
        "records": cmd_records,
        None: cmd_gui,
    }
    try:
        return handlers[args.command](args)
    except UsageError as exc:
        _fail(str(exc), EXIT_BAD_INPUT)
    except JobFailed as exc:
        _fail(str(exc), EXIT_FAILED)
    except KeyboardInterrupt:
        _fail("interrupted", 130)


if __name__ == "__main__":
    raise SystemExit(main())
