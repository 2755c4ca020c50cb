"""The ctypes loader (firmware_sim/device/native.py): ABI and layout checks, clear errors for every
bad
argument, and the C packers against an independent struct-based reference and protocol/."""

from __future__ import annotations

import ctypes
import re
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_sim.device import native
from firmware_sim.device.native import (
    FirmwareCompass,
    FirmwareError,
    crc16,
    pack_accel_frame,
    pack_heading_packet,
    pack_raw_frame,
)
from protocol import gatt, messages, scales
from protocol.crc import crc16_ccitt_false

i16 = st.integers(-32768, 32767)


def test_abi_and_struct_sizes_match() -> None:
    lib = native._lib
    assert lib.compass_abi_version() == native.ABI_VERSION == 6
    assert lib.compass_sizeof_output() == ctypes.sizeof(native._Output)
    assert lib.compass_sizeof_diagnostics() == ctypes.sizeof(native._Diagnostics)
    assert lib.compass_sizeof_fit_result() == ctypes.sizeof(native._FitResult)
    assert lib.compass_sizeof_settings() == ctypes.sizeof(native._Settings)
    assert lib.compass_sizeof_bus() == ctypes.sizeof(native._Bus)
    assert 1024 < lib.compass_sizeof_state() < 8192  # the whole compass, buffer included


def test_loader_errors_are_clear(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(native, "LIBRARY_FILENAME", "nothing-here.so")
    with pytest.raises(FirmwareError, match="pip install -e"):
        native._find_library()
    monkeypatch.undo()
    monkeypatch.setattr(native, "ABI_VERSION", 99)
    with pytest.raises(FirmwareError, match="ABI version 6 != 99"):
        native._load()
    monkeypatch.undo()

    class SilentLib:
        def compass_layout_probe(self, *args: Any) -> None:  # writes nothing
            return None

    with pytest.raises(FirmwareError, match=r"disagrees with compass\.h"):
        native._check_layout(SilentLib(), native._find_library())  # type: ignore[arg-type]
    native._check_layout(native._lib, native._find_library())  # the real one passes


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rate_hz": 0}, "rate"),
        ({"rate_hz": 201}, "rate"),
        ({"rate_hz": 50.0}, "rate"),
        ({"tilt": "compass"}, "tilt"),
        ({"cutoff_hz": 0.0}, "cutoff"),
        ({"recal_interval_s": 0.0}, "recal"),
        ({"recal_interval_s": float("nan")}, "recal"),
    ],
)
def test_bad_construction(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(FirmwareError, match=match):
        FirmwareCompass(**kwargs)


def test_bad_samples_raise_and_change_nothing() -> None:
    c = FirmwareCompass()
    good_m, good_a = (100, 20, -400), (0, 0, 2048)
    c.update(good_m, good_a)
    bad: list[tuple[Any, Any, Any]] = [
        ((float("nan"), 0, 0), good_a, None),
        (good_m, (0, float("inf"), 2048), None),
        ((1.5, 0, 0), good_a, None),
        ((1, 2), good_a, None),
        (good_m, (0, 0, 40000), None),
        (good_m, good_a, (0, 0)),
        ("abc", good_a, None),
        ((None, 0, 0), good_a, None),
    ]
    for m, a, g in bad:
        with pytest.raises(FirmwareError):
            c.update(m, a, g)
    assert c.diagnostics().samples_produced == 1
    for m, a in (
        (np.zeros((5, 3)), np.zeros((4, 3))),
        (np.zeros((5, 2)), np.zeros((5, 2))),
        (np.full((5, 3), np.nan), np.zeros((5, 3))),
        (np.zeros((5, 3)), np.full((5, 3), 1e6)),
        (np.array([["a", "b", "c"]]), np.zeros((1, 3))),
    ):
        with pytest.raises(FirmwareError):
            c.update_batch(m, a)
    with pytest.raises(FirmwareError):
        c.update_batch(np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((4, 3)))
    assert c.diagnostics().samples_produced == 1
    empty = c.update_batch(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(empty.heading_deg) == 0 and empty.packets == []
    # integral floats are accepted as counts
    out = c.update_batch(np.array([[100.0, 20.0, -400.0]]), np.array([[0.0, 0.0, 2048.0]]))
    assert out.counter[0] == 1


def _ref_heading_packet(decideg: list[int], counter: int) -> bytes:
    words = [(h & 0xFFF) | (((counter >> (4 * i)) & 0xF) << 12) for i, h in enumerate(decideg)]
    return struct.pack("<8H", *words)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.one_of(st.integers(0, 3599), st.just(0xFFF)), min_size=8, max_size=8),
    st.integers(0, 0xFFFFFFFF),
)
def test_heading_packet_matches_reference(decideg: list[int], counter: int) -> None:
    assert pack_heading_packet(decideg, counter) == _ref_heading_packet(decideg, counter)


def test_heading_packet_matches_protocol_encoder() -> None:
    from protocol import messages

    headings = [0.0, 359.9, None, 123.4, 0.1, 180.0, None, 271.5]
    decideg = [0xFFF if h is None else round(h * 10) for h in headings]
    for counter in (0, 1, 0xFFFFFFF8, 0x12345678):
        encoded = bytes(messages.HeadingPacket(first_counter=counter, headings_deg=tuple(headings)))
        assert pack_heading_packet(decideg, counter) == encoded


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0xFFFF), st.lists(st.tuples(*[i16] * 9), min_size=1, max_size=13))
def test_raw_frame_matches_reference(counter: int, records: list[tuple[int, ...]]) -> None:
    ref = struct.pack("<H", counter) + b"".join(struct.pack("<9h", *r) for r in records)
    assert pack_raw_frame(counter, records) == ref


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0xFFFFFFFF), st.lists(st.tuples(*[i16] * 3), min_size=1, max_size=40))
def test_accel_frame_matches_reference(counter: int, records: list[tuple[int, ...]]) -> None:
    ref = struct.pack("<I", counter) + b"".join(struct.pack("<3h", *r) for r in records)
    assert pack_accel_frame(counter, records) == ref


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_crc16_matches_protocol(data: bytes) -> None:
    assert crc16(data) == crc16_ccitt_false(data)


def test_crc16_check_value_and_bad_packer_arguments() -> None:
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF
    for args in (
        ([0] * 7, 0),
        ([0] * 9, 0),
        ([3600] + [0] * 7, 0),
        ([-1] + [0] * 7, 0),
        ([0] * 8, -1),
        ([0] * 8, 2**32),
        ([0.5] + [0] * 7, 0),
    ):
        with pytest.raises(FirmwareError):
            pack_heading_packet(*args)
    with pytest.raises(FirmwareError):
        pack_raw_frame(0, [])
    with pytest.raises(FirmwareError):
        pack_raw_frame(0x10000, [[0] * 9])
    with pytest.raises(FirmwareError):
        pack_raw_frame(0, [[0] * 8])
    with pytest.raises(FirmwareError):
        pack_raw_frame(0, [[40000] + [0] * 8])
    with pytest.raises(FirmwareError):
        pack_accel_frame(0, [])
    with pytest.raises(FirmwareError):
        pack_accel_frame(0, [[0, 0]])


def test_fifo_packets_from_the_running_compass() -> None:
    c = FirmwareCompass()
    c.set_stored_calibration(np.zeros(3), np.eye(3))
    outs = [c.update((170, 0, -470), (0, 0, 2048)) for _ in range(24)]
    packets = [(i, o.packet) for i, o in enumerate(outs) if o.packet is not None]
    assert [i for i, _ in packets] == [7, 15, 23]
    for n, (i, pkt) in enumerate(packets):
        assert pkt == _ref_heading_packet([o.heading_decideg for o in outs[i - 7 : i + 1]], 8 * n)
    assert all(o.heading_decideg == 0 for o in outs)  # field points north: heading 0


def _header_defines() -> dict[str, str]:
    """Every #define of the module's headers (compass.h and the per-module headers it includes)."""
    headers = sorted((native.PACKAGE_DIR / "c").glob("compass*.h"))
    defines = {}
    for line in "\n".join(h.read_text() for h in headers).splitlines():
        m = re.match(r"#define (COMPASS_\w+) +([^/]+?)\s*(?:/\*.*)?$", line)
        if m:
            defines[m.group(1)] = m.group(2)
    return defines


def test_header_constants_agree_with_protocol() -> None:
    """The firmware's own copies of the scales and limits are protocol/'s values."""
    d = _header_defines()

    def num(name: str) -> float:
        return float(eval(d[name].replace("f", "").replace("u", "").replace("INT16_MIN", "-32768")))

    assert num("COMPASS_MAG_UT_PER_COUNT") == pytest.approx(scales.MAG_UT_PER_COUNT)
    assert 1 / num("COMPASS_ACCEL_COUNTS_PER_G") == pytest.approx(scales.ACCEL_G_PER_COUNT)
    assert 1 / num("COMPASS_GYRO_COUNTS_PER_DPS") == pytest.approx(scales.GYRO_DPS_PER_COUNT)
    assert num("COMPASS_MAG_SATURATED_COUNTS") == scales.MAG_RANGE_COUNTS
    assert num("COMPASS_ACCEL_SATURATED_HIGH_COUNTS") == scales.ACCEL_RANGE_COUNTS
    assert num("COMPASS_ACCEL_SATURATED_LOW_COUNTS") == -scales.ACCEL_RANGE_COUNTS - 1
    assert num("COMPASS_GYRO_NOT_MEASURED") == scales.GYRO_NOT_MEASURED
    assert num("COMPASS_GYRO_SATURATED_COUNTS") == scales.GYRO_RANGE_COUNTS
    assert num("COMPASS_RATE_MIN_HZ") == gatt.RATE_MIN_HZ
    assert num("COMPASS_RATE_MAX_HZ") == gatt.RATE_MAX_HZ
    assert num("COMPASS_HEADING_INVALID") == gatt.HEADING_INVALID
    assert num("COMPASS_FIFO_LEN") == gatt.HEADINGS_PER_PACKET
    assert num("COMPASS_RAW_RECORD_LEN") == messages.RAW_RECORD_LENGTH
    assert num("COMPASS_ACCEL_RECORD_LEN") == messages.ACCEL_RECORD_LENGTH


def test_saturation_thresholds_are_the_protocol_ranges() -> None:
    c = FirmwareCompass()
    c.set_stored_calibration(np.zeros(3), np.eye(3))
    m_lim, a_lim = scales.MAG_RANGE_COUNTS, scales.ACCEL_RANGE_COUNTS
    for mag, accel, saturated in (
        ((m_lim - 1, 0, -300), (0, 0, 2048), False),
        ((m_lim, 0, -300), (0, 0, 2048), True),
        ((-m_lim + 1, 0, -300), (0, 0, 2048), False),
        ((-m_lim, 0, -300), (0, 0, 2048), True),
        ((170, 0, -470), (a_lim - 1, 0, 0), False),
        ((170, 0, -470), (a_lim, 0, 0), True),
        ((170, 0, -470), (0, -a_lim, 0), False),
        ((170, 0, -470), (0, -a_lim - 1, 0), True),
    ):
        assert c.update(mag, accel).saturated == saturated, (mag, accel)
