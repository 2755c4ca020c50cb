"""Write an accelerometer or gyroscope calibration to a unit: read, write, read back, compare,
commit, check status.

Owns `write_inertial_calibration()` and `InertialWriteBackReport` (a `WriteBackReport`, so the
studio shows its steps as it shows the magnetic one's). A coroutine on the program's one asyncio
loop; it talks to the unit through `CompassClient` (a bare `bleak.BleakClient`, or a fake with
its GATT methods, is wrapped in one) and never raises for a failed step: every step is reported
and the first failure stops the sequence.

compass_inertial_calibration holds both parts (PROTOCOL.md section 9a) and a write replaces
both, so the sequence starts by reading what the unit holds and writes the other part back as
it was (read-modify-write): writing the accelerometer's calibration keeps the gyroscope's bias
and vice versa. The read-back must equal the written bytes exactly (the wire carries f32); if it
does not, the unit is told to DISCARD. COMMIT stores the magnetic and the inertial calibration
together; the status step checks that nothing in RAM is left uncommitted (flag bit 4).

Steps: encode, mtu, read (the value in use), write, read_back, compare, commit, status (and
discard after a failed read-back or compare).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from compass_studio.device.client import CompassClient, GattClient
from compass_studio.device.writeback import (
    StepResult,
    WriteBackReport,
    attempt_gatt,
    discard_step,
)
from protocol import Command, InertialCalibration, ProtocolError, StatusFlags
from protocol.gatt import ATT_NOTIFY_OVERHEAD
from protocol.messages import INERTIAL_CALIBRATION_LENGTH

if TYPE_CHECKING:
    from compass_studio.calibration.inertial import AccelCalibration, GyroCalibration

__all__ = [
    "INERTIAL_WRITE_MIN_MTU",
    "InertialWriteBackReport",
    "merged_inertial_calibration",
    "write_inertial_calibration",
]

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
            ok, value, err = await attempt_gatt(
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
        await discard_step(self.compass, self.steps, self.timeout_s)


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
    ok, _, err = await attempt_gatt(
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
        await _commit_and_check(run)
    return run.report()


async def _commit_and_check(run: _Run) -> None:
    """COMMIT, then the status: nothing in RAM left uncommitted (flag bit 4 clear)."""
    compass, timeout_s = run.compass, run.timeout_s
    run.start()
    ok, _, err = await attempt_gatt(
        lambda: compass.send_command(Command.COMMIT), timeout_s, compass
    )
    if not run.step("commit", ok, "committed to non-volatile memory" if ok else f"commit {err}"):
        return
    run.start()
    try:
        ok, status, err = await attempt_gatt(compass.read_status, timeout_s, compass)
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
