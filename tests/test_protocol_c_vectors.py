"""Golden vectors against the C firmware's own packers (through firmware_sim.device.native, ctypes).

The C code builds the 16-byte compass_data packet, the raw and accel frames and the CRC itself;
these tests compare its bytes with protocol/vectors.json, and decode the packets the firmware's
FIFO emits with the Python decoder.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest

from protocol import HeadingPacket, ProtocolError
from tests.test_protocol_vectors import cases


@pytest.fixture(scope="module")
def native() -> ModuleType:
    import firmware_sim.device.native as module  # fails loudly until helper A's loader exists

    return module


@pytest.mark.parametrize("case", cases("heading_packet"))
def test_c_heading_packet(native: ModuleType, case: dict[str, Any]) -> None:
    data = native.pack_heading_packet(case["headings_decideg"], case["first_counter"])
    assert bytes(data).hex() == case["hex"]


@pytest.mark.parametrize("case", cases("raw_frame"))
def test_c_raw_frame(native: ModuleType, case: dict[str, Any]) -> None:
    data = native.pack_raw_frame(case["first_counter_lo"], case["records"])
    assert bytes(data).hex() == case["hex"]


@pytest.mark.parametrize("case", cases("accel_frame"))
def test_c_accel_frame(native: ModuleType, case: dict[str, Any]) -> None:
    data = native.pack_accel_frame(case["first_counter"], case["records_counts"])
    assert bytes(data).hex() == case["hex"]


@pytest.mark.parametrize(
    "case", cases("crc16") + cases("calibration") + cases("inertial_calibration")
)
def test_c_crc16(native: ModuleType, case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    if "model" in case:  # a calibration value: the CRC covers bytes 0-45
        assert native.crc16(data[:46]) == case["crc"]
    elif "accel_model" in case:  # an inertial calibration value: bytes 0-51
        assert native.crc16(data[:52]) == case["crc"]
    else:
        assert native.crc16(data) == case["crc"]


def test_c_fifo_packets_decode(native: ModuleType) -> None:
    """The packets the firmware's FIFO emits decode, with consecutive counters from 0."""
    compass = native.FirmwareCompass(rate_hz=50)
    compass.start()
    packets = []
    for _ in range(24):  # flat, level, x pointing roughly north-east: a valid field
        out = compass.update((200, -150, -450), (0, 0, 2048))
        if out.packet is not None:
            packets.append(out.packet)
    assert len(packets) == 3
    try:
        decoded = [HeadingPacket.from_bytes(bytes(p)) for p in packets]
    except ProtocolError as exc:  # pragma: no cover - the message says which rule
        pytest.fail(f"firmware packet refused by the Python decoder: {exc}")
    assert [p.first_counter for p in decoded] == [0, 8, 16]


def test_c_fifo_headings_match_python_rounding(native: ModuleType) -> None:
    """Headings in the firmware's packets are the Python encoder's rounding of heading_deg."""
    import math

    compass = native.FirmwareCompass(rate_hz=50, filter_on=False)
    compass.set_stored_calibration((0.0, 0.0, 0.0), ((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    compass.start()
    horizontal_counts = 200.0  # 20 uT horizontal, 45 uT down: a northern field
    headings_deg: list[float] = []
    packets: list[bytes] = []
    for k in range(64):
        psi = math.radians(k * 5.7 + 0.05)  # heading of x, clockwise from north
        # frame x fwd, y left, z up: north in the device frame is (cos psi, sin psi)
        mag = (
            round(horizontal_counts * math.cos(psi)),
            round(horizontal_counts * math.sin(psi)),
            -450,
        )
        out = compass.update(mag, (0, 0, 2048))
        headings_deg.append(out.heading_deg)
        if out.packet is not None:
            packets.append(out.packet)
    assert len(packets) == 8
    for p_index, raw in enumerate(packets):
        pkt = HeadingPacket.from_bytes(bytes(raw))
        assert pkt.first_counter == 8 * p_index
        expected = HeadingPacket(
            pkt.first_counter, tuple(headings_deg[8 * p_index : 8 * p_index + 8])
        )
        for got, want in zip(pkt.headings_decideg, expected.headings_decideg, strict=True):
            assert got != 0xFFF
            assert min((got - want) % 3600, (want - got) % 3600) <= 1  # f32 vs f64 ties
    truth = [(k * 5.7 + 0.05) % 360.0 for k in range(64)]
    worst_deg = max(
        abs((h - t + 180.0) % 360.0 - 180.0) for h, t in zip(headings_deg, truth, strict=True)
    )
    print(f"\nfirmware heading vs truth (counts-quantised field): worst {worst_deg:.2f} deg")
    assert worst_deg < 0.5
