"""Write a calibration to a unit: write -> read back -> compare -> commit -> check status.

Owns `write_calibration()`, `StepResult` and `WriteBackReport`, and for the accelerometer and
gyroscope `write_inertial_calibration()` with `InertialWriteBackReport` (below). A coroutine
on the program's one asyncio loop; it talks to the unit through the compass service's client
(`compass_studio.device.client.CompassClient`; a bare `bleak.BleakClient`, or a fake with its
GATT methods, is wrapped in one). It never raises for a failed step: every step is reported
(name, ok, message, time) and the first failure stops the sequence. If the value read back
differs from the one written, the unit is told to DISCARD (reload its stored calibration) so it
does not run on a value nobody checked.

After a successful write the unit restarts its buffer and heading filter itself (PROTOCOL.md);
the studio must also restart its own: call `LiveCalibrator.reset()` and clear heading views.

compass_inertial_calibration holds both inertial parts (PROTOCOL.md section 9a) and a write
replaces both, so `write_inertial_calibration` starts by reading what the unit holds and writes
the other part back as it was (read-modify-write): writing the accelerometer's calibration keeps
the gyroscope's bias and vice versa. Its read-back must equal the written bytes exactly (the
wire carries f32); if it does not, the unit is told to DISCARD. COMMIT stores the magnetic and
the inertial calibration together; its status step checks that nothing in RAM is left
uncommitted (flag bit 4). Its steps: mtu, read (the value in use), encode, write, read_back,
compare, commit, status (and discard after a failed read-back or compare).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

from compass_studio.device.client import CompassClient, GattClient
from protocol import (
    Calibration,
    CalibrationState,
    Command,
    InertialCalibration,
    ProtocolError,
    StatusFlags,
)
from protocol.gatt import ATT_NOTIFY_OVERHEAD
from protocol.messages import CALIBRATION_LENGTH, INERTIAL_CALIBRATION_LENGTH

if TYPE_CHECKING:
    from compass_studio.calibration.inertial import AccelCalibration, GyroCalibration

_log = logging.getLogger(__name__)

#: smallest ATT MTU that carries the calibration write (48 bytes + opcode and handle: 51)
CALIBRATION_WRITE_MIN_MTU = CALIBRATION_LENGTH + ATT_NOTIFY_OVERHEAD
#: why a GATT step failed (the start of its message)
LINK_LOST = "link lost"
TIMED_OUT = "timed out"
REFUSED = "refused"

#: read-back tolerances (the wire carries f32: a correct unit echoes the bytes exactly)
OFFSET_TOLERANCE_UT = 1e-3
SOFT_IRON_TOLERANCE = 1e-5
FIELD_TOLERANCE_UT = 1e-3
FIT_ERROR_TOLERANCE_PCT = 1e-3

T = TypeVar("T")


@dataclass(frozen=True)
class StepResult:
    """One step of the write-back: `name` in encode, mtu, write, read_back, compare, commit,
    status (and discard after a failed compare)."""

    name: str
    ok: bool
    message: str
    elapsed_s: float = 0.0

    @property
    def cause(self) -> str:
        """LINK_LOST, TIMED_OUT or REFUSED for a failed GATT step, else ""."""
        for cause in (LINK_LOST, TIMED_OUT, REFUSED):
            if f" {cause}: " in f" {self.message}":
                return cause
        return ""


@dataclass(frozen=True)
class WriteBackReport:
    """Every step in order; `ok` only when the calibration is written, verified and committed."""

    steps: tuple[StepResult, ...]
    calibration: Calibration | None
    read_back: Calibration | None = None

    @property
    def ok(self) -> bool:
        return bool(self.steps) and all(s.ok for s in self.steps) and self.committed

    @property
    def committed(self) -> bool:
        return any(s.name == "commit" and s.ok for s in self.steps)

    @property
    def link_lost(self) -> bool:
        """The sequence stopped because the link dropped (the unit's state is then unknown
        until it is read again)."""
        failed = self.failed_step
        return failed is not None and failed.cause == LINK_LOST

    @property
    def failed_step(self) -> StepResult | None:
        return next((s for s in self.steps if not s.ok), None)

    def summary(self) -> str:
        return "; ".join(f"{s.name} {'ok' if s.ok else 'FAILED'}: {s.message}" for s in self.steps)


def compare_calibrations(written: Calibration, read: Calibration) -> list[str]:
    """Differences beyond tolerance, in words (empty: equal)."""
    problems = []
    if written.model != read.model:
        problems.append(f"model {read.model} read back, {written.model} written")
    for i, axis in enumerate("xyz"):
        d = abs(written.offset_ut[i] - read.offset_ut[i])
        if not d <= OFFSET_TOLERANCE_UT:
            problems.append(
                f"offset {axis} {read.offset_ut[i]:.4f} uT read back, "
                f"{written.offset_ut[i]:.4f} written"
            )
    for i in range(3):
        for j in range(i, 3):
            d = abs(written.soft_iron_inverse[i][j] - read.soft_iron_inverse[i][j])
            if not d <= SOFT_IRON_TOLERANCE:
                problems.append(
                    f"W^-1[{i}][{j}] {read.soft_iron_inverse[i][j]:.6f} read back, "
                    f"{written.soft_iron_inverse[i][j]:.6f} written"
                )
    if not abs(written.field_ut - read.field_ut) <= FIELD_TOLERANCE_UT:
        problems.append(f"field {read.field_ut:.3f} uT read back, {written.field_ut:.3f} written")
    if not abs(written.fit_error_pct - read.fit_error_pct) <= FIT_ERROR_TOLERANCE_PCT:
        problems.append(
            f"fit error {read.fit_error_pct:.3f} % read back, {written.fit_error_pct:.3f} written"
        )
    return problems


async def write_calibration(
    client: CompassClient | GattClient,
    calibration: Calibration | Callable[[], Calibration],
    *,
    commit: bool = True,
    timeout_s: float = 10.0,
) -> WriteBackReport:
    """Write `calibration` to the unit behind `client` and report every step.

    `calibration` may be a callable building it (e.g. ``fit.to_protocol``): an error there is
    reported as the failed "encode" step instead of raised.
    """
    compass = CompassClient.of(client)
    steps: list[StepResult] = []

    def step(name: str, ok: bool, message: str, start: float) -> bool:
        result = StepResult(name, ok, message, time.perf_counter() - start)
        steps.append(result)
        (_log.info if ok else _log.warning)("write-back %s: %s", name, message)
        return ok

    t0 = time.perf_counter()
    try:
        cal = calibration() if callable(calibration) else calibration
        payload = bytes(cal)
    except (ProtocolError, ValueError, TypeError) as exc:
        step("encode", False, f"calibration cannot be encoded: {exc}", t0)
        return WriteBackReport(tuple(steps), None)
    step("encode", True, f"{len(payload)} bytes, model {cal.model}", t0)

    mtu = compass.mtu_size
    if mtu is not None:
        t0 = time.perf_counter()
        if not step(
            "mtu",
            mtu >= CALIBRATION_WRITE_MIN_MTU,
            f"ATT MTU {mtu}"
            + ("" if mtu >= CALIBRATION_WRITE_MIN_MTU else f", {CALIBRATION_WRITE_MIN_MTU} needed"),
            t0,
        ):
            return WriteBackReport(tuple(steps), cal)

    t0 = time.perf_counter()
    ok, _, err = await _attempt(lambda: compass.write_calibration(payload), timeout_s, compass)
    if not step("write", ok, "written (with response)" if ok else f"write {err}", t0):
        return WriteBackReport(tuple(steps), cal)

    t0 = time.perf_counter()
    try:
        ok, read, err = await _attempt(compass.read_calibration, timeout_s, compass)
    except ProtocolError as exc:
        step("read_back", False, f"unit returned an invalid calibration: {exc}", t0)
        await _discard(compass, steps, timeout_s)
        return WriteBackReport(tuple(steps), cal)
    if not ok or read is None:
        step("read_back", False, f"read {err}", t0)
        await _discard(compass, steps, timeout_s)
        return WriteBackReport(tuple(steps), cal)
    step("read_back", True, f"{len(bytes(read))} bytes, model {read.model}", t0)

    t0 = time.perf_counter()
    problems = compare_calibrations(cal, read)
    if not step(
        "compare",
        not problems,
        "read back equals the value written" if not problems else "; ".join(problems),
        t0,
    ):
        await _discard(compass, steps, timeout_s)
        return WriteBackReport(tuple(steps), cal, read)
    if commit:
        await _commit_and_check(compass, step, timeout_s)
    return WriteBackReport(tuple(steps), cal, read)


#: Records one step (name, ok, message, start time) and returns ok.
_Step = Callable[[str, bool, str, float], bool]


async def _commit_and_check(compass: CompassClient, step: _Step, timeout_s: float) -> None:
    """The commit step, then the status step: the unit says the calibration is in its NVM."""
    t0 = time.perf_counter()
    ok, _, err = await _attempt(lambda: compass.send_command(Command.COMMIT), timeout_s, compass)
    if not step("commit", ok, "committed to non-volatile memory" if ok else f"commit {err}", t0):
        return
    t0 = time.perf_counter()
    try:
        ok, status, err = await _attempt(compass.read_status, timeout_s, compass)
    except ProtocolError as exc:
        step("status", False, f"invalid status: {exc}", t0)
        return
    if not ok or status is None:
        step("status", False, f"status read {err}", t0)
        return
    in_nvm = bool(status.flags & StatusFlags.CALIBRATION_IN_NVM)
    pending = bool(status.flags & StatusFlags.CALIBRATION_UNCOMMITTED)
    stored = status.calibration_state in (
        CalibrationState.STORED,
        CalibrationState.STORED_AND_RUNTIME,
    )
    step(
        "status",
        in_nvm and not pending and stored,
        f"unit {status.serial:#06x}: calibration in NVM {in_nvm}, uncommitted {pending}, "
        f"state {status.calibration_state.name}",
        t0,
    )


async def _attempt(
    call: Callable[[], Awaitable[T]], timeout_s: float, client: object = None
) -> tuple[bool, T | None, str]:
    """Run one GATT operation; (True, result, "") or (False, None, why): "link lost: ...",
    "timed out: ..." or "refused: ..." (the unit answered with an error). An answer that
    cannot be decoded raises ProtocolError: the caller words that step's failure."""
    try:
        return True, await asyncio.wait_for(call(), timeout_s), ""
    except TimeoutError:
        why = f"{TIMED_OUT}: no answer within {timeout_s:g} s"
    except (asyncio.CancelledError, ProtocolError):
        raise
    except Exception as exc:  # noqa: BLE001 - every bleak backend's errors: report, never raise
        why = f"{REFUSED}: {type(exc).__name__}: {exc}"
    if getattr(client, "is_connected", True) is False:
        why = f"{LINK_LOST}: the unit disconnected ({why})"
    return False, None, why


async def discard_calibration(
    client: CompassClient | GattClient, *, timeout_s: float = 10.0
) -> StepResult:
    """Tell the unit to drop an uncommitted calibration (reload its stored one)."""
    steps: list[StepResult] = []
    await _discard(CompassClient.of(client), steps, timeout_s)
    return steps[0]


async def _discard(compass: CompassClient, steps: list[StepResult], timeout_s: float) -> None:
    t0 = time.perf_counter()
    ok, _, err = await _attempt(lambda: compass.send_command(Command.DISCARD), timeout_s, compass)
    message = "unit told to reload its stored calibration" if ok else err
    steps.append(StepResult("discard", ok, message, time.perf_counter() - t0))


# ---------------------------------------------------------------- accelerometer and gyroscope

#: smallest ATT MTU that carries the write (54 bytes + opcode and handle: 57)
INERTIAL_WRITE_MIN_MTU = INERTIAL_CALIBRATION_LENGTH + ATT_NOTIFY_OVERHEAD
_WRITABLE_ACCEL_MODELS = (7, 10)


@dataclass(frozen=True)
class InertialWriteBackReport(WriteBackReport):
    """The steps (as `WriteBackReport`; its magnetic `calibration` is None here), the value
    written (`inertial`: the unit's other part kept) and the value read back."""

    inertial: InertialCalibration | None = None
    inertial_read_back: InertialCalibration | None = None
    sensor: str = ""


def merged_inertial_calibration(
    current: InertialCalibration, calibration: AccelCalibration | GyroCalibration
) -> InertialCalibration:
    """`current` with the part `calibration` measures replaced (ProtocolError or ValueError
    when it cannot be written: a verdict other than good or acceptable, or beyond the
    protocol's plausibility rules)."""
    from compass_studio.calibration.inertial import AccelCalibration

    if not calibration.verdict.accepted:
        raise ValueError(
            f"verdict {calibration.verdict.value}: only a good or acceptable calibration is "
            f"written ({'; '.join(calibration.reasons) or 'no reasons given'})"
        )
    if isinstance(calibration, AccelCalibration):
        if calibration.model not in _WRITABLE_ACCEL_MODELS:
            raise ValueError(
                f"accelerometer model {calibration.model}: only 7 or 10 can be written"
            )
        return current.with_accel(calibration.bias_mps2, calibration.scale, model=calibration.model)
    return current.with_gyro(calibration.bias_radps)


def _sensor(calibration: object) -> str:
    return "accel" if hasattr(calibration, "scale") else "gyro"


def _differences(written: InertialCalibration, read: InertialCalibration) -> list[str]:
    """Which parts differ, in words (empty: the bytes are equal)."""
    if bytes(written) == bytes(read):
        return []
    problems = []
    accel_w = (written.accel_model, written.accel_bias_mps2, written.accel_scale)
    accel_r = (read.accel_model, read.accel_bias_mps2, read.accel_scale)
    if accel_w != accel_r:
        problems.append(
            f"accelerometer model {read.accel_model} bias {read.accel_bias_mps2} read back, "
            f"model {written.accel_model} bias {written.accel_bias_mps2} written"
        )
    if (written.gyro_model, written.gyro_bias_radps) != (read.gyro_model, read.gyro_bias_radps):
        problems.append(
            f"gyroscope bias {read.gyro_bias_radps} read back, {written.gyro_bias_radps} written"
        )
    return problems or ["the bytes read back differ from the bytes written"]


class _Run:
    """One write-back's steps, in order."""

    def __init__(self, compass: CompassClient, sensor: str, timeout_s: float) -> None:
        self.compass = compass
        self.sensor = sensor
        self.timeout_s = timeout_s
        self.steps: list[StepResult] = []
        self.written: InertialCalibration | None = None
        self.read_back: InertialCalibration | None = None
        self.t0 = time.perf_counter()

    def start(self) -> None:
        self.t0 = time.perf_counter()

    def step(self, name: str, ok: bool, message: str) -> bool:
        self.steps.append(StepResult(name, ok, message, time.perf_counter() - self.t0))
        return ok

    def report(self) -> InertialWriteBackReport:
        return InertialWriteBackReport(
            tuple(self.steps), None, None, self.written, self.read_back, self.sensor
        )

    async def read(self, name: str) -> InertialCalibration | None:
        """Read the characteristic as step `name` (None: the step failed)."""
        self.start()
        try:
            ok, value, err = await _attempt(
                self.compass.read_inertial_calibration, self.timeout_s, self.compass
            )
        except ProtocolError as exc:
            self.step(name, False, f"unit returned an invalid inertial calibration: {exc}")
            return None
        if not ok or value is None:
            self.step(name, False, f"read {err}")
            return None
        self.step(
            name, True, f"accelerometer model {value.accel_model}, gyroscope {value.gyro_model}"
        )
        return value

    async def discard(self) -> None:
        await _discard(self.compass, self.steps, self.timeout_s)


async def write_inertial_calibration(
    client: CompassClient | GattClient,
    calibration: AccelCalibration | GyroCalibration,
    *,
    commit: bool = True,
    timeout_s: float = 10.0,
) -> InertialWriteBackReport:
    """Write an accelerometer or gyroscope calibration (`calibration.inertial`'s result) to
    the unit behind `client`, keeping the unit's other part, and report every step."""
    run = _Run(CompassClient.of(client), _sensor(calibration), timeout_s)
    mtu = run.compass.mtu_size
    enough = mtu is None or mtu >= INERTIAL_WRITE_MIN_MTU
    if mtu is not None and not run.step(
        "mtu", enough, f"ATT MTU {mtu}" + ("" if enough else f", {INERTIAL_WRITE_MIN_MTU} needed")
    ):
        return run.report()
    current = await run.read("read")
    if current is None:
        return run.report()
    run.start()
    try:
        run.written = merged_inertial_calibration(current, calibration)
    except (ProtocolError, ValueError, TypeError) as exc:
        run.step("encode", False, f"calibration cannot be encoded: {exc}")
        return run.report()
    payload = bytes(run.written)
    kept = "gyroscope" if run.sensor == "accel" else "accelerometer"
    run.step("encode", True, f"{len(payload)} bytes, {run.sensor} set, the unit's {kept} part kept")
    run.start()
    ok, _, err = await _attempt(
        lambda: run.compass.write_inertial_calibration(payload), timeout_s, run.compass
    )
    if not run.step("write", ok, "written (with response)" if ok else f"write {err}"):
        return run.report()
    run.read_back = await run.read("read_back")
    if run.read_back is None:
        await run.discard()
        return run.report()
    run.start()
    problems = _differences(run.written, run.read_back)
    if not run.step(
        "compare",
        not problems,
        "read back equals the value written" if not problems else "; ".join(problems),
    ):
        await run.discard()
        return run.report()
    if commit:
        await _commit_and_check_inertial(run)
    return run.report()


async def _commit_and_check_inertial(run: _Run) -> None:
    """COMMIT, then the status: nothing in RAM left uncommitted (flag bit 4 clear)."""
    compass, timeout_s = run.compass, run.timeout_s
    run.start()
    ok, _, err = await _attempt(lambda: compass.send_command(Command.COMMIT), timeout_s, compass)
    if not run.step("commit", ok, "committed to non-volatile memory" if ok else f"commit {err}"):
        return
    run.start()
    try:
        ok, status, err = await _attempt(compass.read_status, timeout_s, compass)
    except ProtocolError as exc:
        run.step("status", False, f"invalid status: {exc}")
        return
    if not ok or status is None:
        run.step("status", False, f"status read {err}")
        return
    pending = bool(status.flags & StatusFlags.CALIBRATION_UNCOMMITTED)
    run.step(
        "status",
        not pending,
        f"unit {status.serial:#06x}: uncommitted {pending}",
    )
