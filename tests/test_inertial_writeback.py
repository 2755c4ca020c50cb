"""`write_inertial_calibration` against the emulated unit's GATT values: each part written with
the other kept, every step reported, a read-back that differs discarded, refusals."""

from __future__ import annotations

import asyncio

from compass_studio.calibration.inertial import AccelCalibration, GyroCalibration
from compass_studio.calibration.model import Verdict
from compass_studio.device.writeback import write_inertial_calibration
from firmware_sim.device.unit import EmulatedUnit
from protocol import (
    COMPASS_INERTIAL_CALIBRATION,
    InertialCalibration,
    StatusFlags,
    characteristic_by_uuid,
    crc16_ccitt_false,
)

SCALE = ((1.01, 0.002, -0.003), (0.002, 0.99, 0.001), (-0.003, 0.001, 1.004))
ACCEL = AccelCalibration(
    Verdict.GOOD, (0.11, -0.07, 0.03), SCALE, 0.004, 6, ("+X", "-X", "+Y", "-Y", "+Z", "-Z"), 12, 10
)
GYRO = GyroCalibration(Verdict.ACCEPTABLE, (0.003, -0.002, 0.001), (1e-4, 1e-4, 1e-4), 3.0)


class UnitGatt:
    """The GATT methods bleak offers, on an emulated unit (`corrupt`: the read-back of the
    inertial calibration returns one byte changed, as a faulty unit might)."""

    def __init__(self, unit: EmulatedUnit, *, mtu: int = 247, corrupt: bool = False) -> None:
        self.unit = unit
        self.mtu_size = mtu
        self.corrupt = corrupt
        self.writes: list[str] = []

    async def read_gatt_char(self, uuid: str) -> bytearray:
        data = bytearray(self.unit.read(characteristic_by_uuid(uuid)))
        if self.corrupt and uuid == COMPASS_INERTIAL_CALIBRATION.uuid and self.writes:
            data[4] ^= 0x01
            body = bytes(data[:52])
            data[52:54] = crc16_ccitt_false(body).to_bytes(2, "little")
        return data

    async def write_gatt_char(self, uuid: str, data: bytes, response: bool | None = None) -> None:
        self.writes.append(characteristic_by_uuid(uuid).name)
        self.unit.write(characteristic_by_uuid(uuid), bytes(data))


def _held(unit: EmulatedUnit) -> InertialCalibration:
    return InertialCalibration.from_bytes(unit.read(COMPASS_INERTIAL_CALIBRATION))


def test_each_part_is_written_and_the_other_kept() -> None:
    unit = EmulatedUnit()
    gatt = UnitGatt(unit)
    first = asyncio.run(write_inertial_calibration(gatt, GYRO))
    assert first.ok, first.summary()
    assert [s.name for s in first.steps] == [
        "mtu", "read", "encode", "write", "read_back", "compare", "commit", "status"
    ]  # fmt: skip
    second = asyncio.run(write_inertial_calibration(gatt, ACCEL))
    assert second.ok, second.summary()
    held = _held(unit)
    assert held.gyro_model == 1 and held.accel_model == 10
    assert (
        held.gyro_bias_radps
        == InertialCalibration.none().with_gyro(GYRO.bias_radps).gyro_bias_radps
    )
    assert second.inertial == held == second.inertial_read_back
    assert second.sensor == "accel" and second.calibration is None
    assert unit.nvm.inertial == held
    assert not unit.status().flags & StatusFlags.CALIBRATION_UNCOMMITTED


def test_a_read_back_that_differs_is_discarded() -> None:
    unit = EmulatedUnit()
    report = asyncio.run(write_inertial_calibration(UnitGatt(unit, corrupt=True), ACCEL))
    assert not report.ok
    failed = report.failed_step
    assert failed is not None and failed.name == "compare"
    assert "accelerometer" in failed.message
    assert report.steps[-1].name == "discard" and report.steps[-1].ok
    assert _held(unit) == InertialCalibration.none()  # the unit reloaded what NVM holds


def test_what_cannot_be_written_is_not_written() -> None:
    unit = EmulatedUnit()
    gatt = UnitGatt(unit)
    poor = GyroCalibration(Verdict.POOR, (0.0, 0.0, 0.0), (1e-4,) * 3, 1.0, ("only 1.0 s still",))
    report = asyncio.run(write_inertial_calibration(gatt, poor))
    assert report.failed_step is not None and report.failed_step.name == "encode"
    assert "verdict poor" in report.failed_step.message
    wild = GyroCalibration(Verdict.GOOD, (0.9, 0.0, 0.0), (1e-4,) * 3, 8.0)  # 52 deg/s
    report = asyncio.run(write_inertial_calibration(gatt, wild))
    assert report.failed_step is not None and report.failed_step.name == "encode"
    assert "30 deg/s" in report.failed_step.message
    small = asyncio.run(write_inertial_calibration(UnitGatt(unit, mtu=23), ACCEL))
    assert small.failed_step is not None and small.failed_step.name == "mtu"
    assert gatt.writes == [] and _held(unit) == InertialCalibration.none()


async def test_over_bleak_a_write_that_is_not_plausible_gets_its_att_error() -> None:
    """On the virtual radio through bleak: an implausible value is refused with 0x80, a short
    one with 0x0D, and then the write-back of a good calibration goes through."""
    from bleak import BleakClient, BleakScanner
    from bleak.exc import BleakGATTProtocolError

    from firmware_sim.radio.bleak_backend import BumbleClient, bumble_backend_kwargs
    from firmware_sim.radio.virtual_radio import VirtualRadio
    from protocol import pack_inertial_calibration_fields

    radio = VirtualRadio()
    try:
        unit = EmulatedUnit()
        await radio.add_unit(unit)
        device = await BleakScanner.find_device_by_name(
            unit.name, timeout=5.0, **bumble_backend_kwargs(radio).scanner
        )
        assert device is not None
        uuid = COMPASS_INERTIAL_CALIBRATION.uuid
        implausible = pack_inertial_calibration_fields(
            1, 10, 1, (6.0, 0.0, 0.0), (1, 1, 1, 0, 0, 0), (0.0, 0.0, 0.0)
        )
        async with BleakClient(device, backend=BumbleClient) as client:
            for data, code in ((implausible, 0x80), (implausible[:50], 0x0D)):
                try:
                    await asyncio.wait_for(client.write_gatt_char(uuid, data, response=True), 5.0)
                except BleakGATTProtocolError as exc:
                    assert int(exc.code) == code
                else:
                    raise AssertionError(f"{data.hex()} was accepted")
            assert _held(unit) == InertialCalibration.none()
            report = await write_inertial_calibration(client, ACCEL)
            assert report.ok, report.summary()
        assert _held(unit).accel_model == 10
    finally:
        await radio.close()
