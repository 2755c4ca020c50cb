"""What every job checks the same way: output paths, link options, and BLE failures.

Owns `check_output()` (an output is never one of the job's inputs, compared by file identity,
through symlinks and hard links; never a directory; its directory exists and is writable),
`same_file()`, `write_failed()` (an OSError while writing an output as one line), `link_spec()`
(the checked `LinkSpec` of `--sim` / `--hci` / the OS stack: a malformed HCI moniker or an
unknown motion is bad input), and `run_ble()` (awaits a BLE job; link, session and transport
failures become `JobFailed`). Pure except `run_ble`, which runs on the CLI's one asyncio loop.
"""

from __future__ import annotations

import logging
import math
import os
import re
import sys
from collections.abc import Coroutine, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from compass_studio.jobs.errors import BadInput, JobError, JobFailed
from protocol.gatt import RATE_MAX_HZ, RATE_MIN_HZ

if TYPE_CHECKING:  # the link (and bleak under it) is imported by the jobs that use one
    from compass_studio.device.link import LinkSpec

__all__ = [
    "BLE_LINK_INTERVAL_MAX_MS",
    "BLE_LINK_INTERVAL_MIN_MS",
    "DURATION_MAX_S",
    "NO_BLUETOOTH_STACK",
    "check_hci_moniker",
    "check_output",
    "check_report_path",
    "link_spec",
    "run_ble",
    "same_file",
    "write_failed",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

#: The longest duration or timeout a job accepts (a week): beyond it a number is a typo.
DURATION_MAX_S = 7 * 24 * 3600.0
#: A BLE connection interval: 7.5 ms to 4 s in steps of 1.25 ms (Core Specification, Vol 6,
#: Part B, 4.5.1); 0 = the instant link.
BLE_LINK_INTERVAL_MIN_MS = 7.5
BLE_LINK_INTERVAL_MAX_MS = 4000.0
_LINK_INTERVAL_STEP_MS = 1.25

#: Bumble's transport schemes (bumble.transport.open_transport) and which take HOST:PORT.
_HCI_SCHEMES = frozenset(
    {
        "serial", "udp", "tcp-client", "tcp-server", "ws-client", "ws-server", "pty", "file",
        "vhci", "hci-socket", "usb", "pyusb", "android-emulator", "android-netsim", "unix",
        "unix-client", "unix-server",
    }
)  # fmt: skip
_HOST_PORT_SCHEMES = frozenset({"tcp-client", "tcp-server", "ws-client", "ws-server"})
_NEEDS_SPEC = frozenset({"serial", "udp", *_HOST_PORT_SCHEMES, "file", "unix", "unix-client"})

#: What the user is told when the OS stack cannot even be reached (Linux: no system D-Bus).
NO_BLUETOOTH_STACK = (
    "no Bluetooth stack: the system D-Bus/BlueZ is not running (no adapter?); "
    "use --sim for the emulated unit"
)


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether `a` and `b` name the same existing file (device and inode: links count)."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_output(out: Path, *, option: str, inputs: Sequence[tuple[str, Path | None]] = ()) -> None:
    """Refuse (BadInput) an output that is an input, a directory, or in a missing or read-only
    directory. `inputs`: (what, path) of every file the job reads."""
    for what, path in inputs:
        if path is not None and same_file(out, path):
            raise BadInput(f"{option} {out} is the {what} {path}: it would be overwritten")
    if out.is_dir():
        raise BadInput(f"{option} {out}: is a directory")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise BadInput(f"{option} {out}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BadInput(f"{option} {out}: directory {parent} is not writable")


def check_report_path(pdf: Path, inputs: Sequence[Path | None]) -> None:
    """A QA report `R.pdf` (its CSV `R.csv` goes beside it): a .pdf name, and neither file one
    of the job's inputs or outputs (BadInput)."""
    if pdf.suffix.lower() != ".pdf":
        raise BadInput(f"--report {pdf}: the report is a PDF (name it R.pdf; R.csv goes beside)")
    csv_path = pdf.with_suffix(".csv")
    check_output(csv_path, option="--report (its CSV)")
    for path in inputs:
        if path is not None and (same_file(csv_path, path) or csv_path == path):
            raise BadInput(f"--report {pdf}: its CSV {csv_path} would overwrite {path}")


def write_failed(path: Path, exc: OSError) -> JobFailed:
    """An output that could not be written (full or read-only file system, ...)."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    return JobFailed(f"cannot write {path}: {reason}")


def check_hci_moniker(moniker: str) -> str:
    """A Bumble HCI transport moniker, checked for form (BadInput if malformed)."""
    text = moniker.strip()
    if not text:
        raise BadInput("--hci: empty transport moniker (e.g. tcp-client:127.0.0.1:PORT)")
    scheme, sep, spec = text.partition(":")
    if scheme not in _HCI_SCHEMES:
        known = ", ".join(sorted(_HCI_SCHEMES))
        raise BadInput(f"--hci {moniker}: unknown transport {scheme!r} (one of {known})")
    if scheme in _NEEDS_SPEC and not (sep and spec):
        raise BadInput(f"--hci {moniker}: {scheme} needs a target, e.g. {scheme}:HOST:PORT")
    if scheme in _HOST_PORT_SCHEMES:
        spec = re.sub(r"^\[[^\]]*\]", "", spec)  # Bumble's [key=value] metadata
        host, _, port_text = spec.rpartition(":")
        low = 0 if scheme.endswith("-server") else 1
        if not host or not port_text.isdigit() or not low <= int(port_text) <= 65535:
            raise BadInput(f"--hci {moniker}: expected {scheme}:HOST:PORT, PORT {low}-65535")
    return text


def check_rate(rate_hz: int) -> None:
    """BadInput unless the unit can stream at `rate_hz` (the protocol's range)."""
    if not RATE_MIN_HZ <= rate_hz <= RATE_MAX_HZ:
        raise BadInput(f"--rate {rate_hz}: the unit runs at {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz")


def check_duration(option: str, value_s: float) -> float:
    """A positive, finite duration of at most `DURATION_MAX_S`."""
    if not math.isfinite(value_s) or value_s <= 0 or value_s > DURATION_MAX_S:
        raise BadInput(
            f"{option} {value_s:g}: must be more than 0 and at most {DURATION_MAX_S:g} s"
        )
    return value_s


def _check_link_interval(value_ms: float) -> float:
    steps = value_ms / _LINK_INTERVAL_STEP_MS
    in_range = BLE_LINK_INTERVAL_MIN_MS <= value_ms <= BLE_LINK_INTERVAL_MAX_MS
    if value_ms == 0.0 or (in_range and abs(steps - round(steps)) < 1e-9):
        return value_ms
    raise BadInput(
        f"--link-interval-ms {value_ms:g}: a BLE connection interval is "
        f"{BLE_LINK_INTERVAL_MIN_MS:g}-{BLE_LINK_INTERVAL_MAX_MS:g} ms in steps of "
        f"{_LINK_INTERVAL_STEP_MS:g} ms (e.g. 7.5, 15, 30), or 0 for the instant link"
    )


def link_spec(
    *,
    sim: bool,
    hci: str | None,
    scenario: str | None,
    seed: int,
    link_interval_ms: float | None,
    default_scenario: str | None = None,
    hard_iron_step: str | None = None,
    accel_errors: bool = False,
) -> LinkSpec:
    """The checked link of a job (BadInput for a malformed or contradictory choice);
    hard_iron_step is the emulator's `UT@S` text, accel_errors its `--accel-errors`."""
    from compass_studio.device.link import LinkSpec, parse_sim_hard_iron_step, sim_scenarios

    if link_interval_ms is not None and not sim:
        raise BadInput("--link-interval-ms needs --sim")
    if scenario is not None and not sim:
        raise BadInput("--scenario needs --sim")
    if hard_iron_step is not None and not sim:
        raise BadInput("--hard-iron-step needs --sim")
    if accel_errors and not sim:
        raise BadInput("--accel-errors needs --sim")
    step = None
    if hard_iron_step is not None:
        try:
            step = parse_sim_hard_iron_step(hard_iron_step)
        except ValueError as exc:
            raise BadInput(f"--hard-iron-step {exc}") from exc
    if hci is not None:
        hci = check_hci_moniker(hci)
    interval = None if link_interval_ms is None else _check_link_interval(link_interval_ms)
    if sim:
        scenario = scenario or default_scenario
        known = sim_scenarios()
        if scenario is not None and known and scenario not in known:
            raise BadInput(f"--scenario {scenario}: unknown motion (one of {', '.join(known)})")
    return LinkSpec(
        sim=sim,
        hci=hci,
        scenario=scenario,
        seed=seed,
        link_interval_ms=interval or None,
        hard_iron_step=step,
        accel_errors=accel_errors,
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


async def run_ble(job: Coroutine[Any, Any, T], spec: LinkSpec) -> T:
    """Await a BLE job; link, session and transport failures become JobFailed (exit 1).

    On an HCI link, Bumble's transports raise what their drivers raise (libusb errors, an
    OverflowError for a port it cannot use, ...): whatever escapes there is reported as the
    transport being unreachable (the traceback is logged at debug level, `-vv`)."""
    from bleak.exc import BleakError

    from compass_studio.device.link import LinkError
    from compass_studio.device.session import SessionError

    try:
        return await job
    except (LinkError, SessionError, BleakError, TimeoutError) as exc:
        raise JobFailed(_explain(exc)) from exc
    except OSError as exc:
        raise JobFailed(f"the {spec.description}: {exc.strerror or exc}") from exc
    except Exception as exc:
        if spec.hci is None or isinstance(exc, JobError):
            raise
        log.debug("HCI transport %s failed", spec.hci, exc_info=True)
        raise JobFailed(
            f"cannot reach the HCI transport {spec.hci}: {type(exc).__name__}: {exc}"
        ) from exc
