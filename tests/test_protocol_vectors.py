"""Golden vectors (protocol/vectors.json): Python encoders and decoders, byte for byte."""

from __future__ import annotations

import json
from collections.abc import Callable
from importlib import resources
from typing import Any

import pytest

from protocol import (
    AccelFrame,
    AccelMode,
    Calibration,
    Command,
    Ctrl,
    ErrorKind,
    HeadingPacket,
    InertialCalibration,
    Interval,
    ProtocolError,
    RawFrame,
    RawRecord,
    Refresh,
    Status,
    StatusFlags,
    advertising_data,
    crc16_ccitt_false,
    local_name,
    parse_advertising_data,
)
from protocol.make_vectors import build
from protocol.messages import CalibrationState, TiltMode

VECTORS: dict[str, Any] = json.loads(
    resources.files("protocol").joinpath("vectors.json").read_text(encoding="ascii")
)


def cases(kind: str) -> list[Any]:
    return [pytest.param(c, id=c.get("name", str(i))) for i, c in enumerate(VECTORS[kind])]


DECODERS: dict[str, Callable[[bytes], object]] = {
    "heading_packet": HeadingPacket.from_bytes,
    "ctrl": Ctrl.from_bytes,
    "interval": Interval.from_bytes,
    "refresh": Refresh.from_bytes,
    "raw_frame": RawFrame.from_bytes,
    "accel_frame_mps2": lambda b: AccelFrame.from_bytes(b, AccelMode.MPS2),
    "accel_frame_degrees": lambda b: AccelFrame.from_bytes(b, AccelMode.DEGREES),
    "calibration": Calibration.from_bytes,
    "inertial_calibration": InertialCalibration.from_bytes,
    "status": Status.from_bytes,
    "command": Command.decode,
}


def test_vectors_file_is_what_the_generator_writes() -> None:
    assert build() == VECTORS  # regenerate with `python -m protocol.make_vectors`


def test_every_message_kind_has_vectors() -> None:
    for key in (
        "heading_packet",
        "ctrl",
        "interval",
        "refresh",
        "raw_frame",
        "accel_frame",
        "calibration",
        "inertial_calibration",
        "status",
        "command",
        "crc16",
        "advertising",
    ):
        assert len(VECTORS[key]) >= 2, key
    kinds = {c["message"] for c in VECTORS["invalid"]}
    assert kinds == set(DECODERS), kinds ^ set(DECODERS)


@pytest.mark.parametrize("case", cases("heading_packet"))
def test_heading_packet(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    headings = tuple(case["headings_deg"])
    pkt = HeadingPacket.from_bytes(data)
    assert pkt.first_counter == case["first_counter"]
    assert pkt.headings_deg == headings
    assert pkt.headings_decideg == tuple(case["headings_decideg"])
    assert bytes(HeadingPacket(case["first_counter"], headings)) == data
    assert (
        bytes(HeadingPacket.from_decideg(case["first_counter"], case["headings_decideg"])) == data
    )
    if "encode_from_deg" in case:
        assert bytes(HeadingPacket(case["first_counter"], tuple(case["encode_from_deg"]))) == data


@pytest.mark.parametrize("case", cases("ctrl"))
def test_ctrl(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    ctrl = Ctrl(
        streaming=case["streaming"],
        filter_on=case["filter_on"],
        accel_mode=AccelMode[case["accel_mode"]],
        raw_on=case["raw_on"],
        gyro_tilt=case["gyro_tilt"],
        fused_tilt=case["fused_tilt"],
    )
    assert Ctrl.from_bytes(data) == ctrl
    assert bytes(ctrl) == data
    assert ctrl.tilt is TiltMode[case["tilt"]]


@pytest.mark.parametrize("case", cases("interval"))
def test_interval(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    assert Interval.from_bytes(data) == Interval(case["rate_hz"])
    assert bytes(Interval(case["rate_hz"])) == data


@pytest.mark.parametrize("case", cases("refresh"))
def test_refresh(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    assert Refresh.from_bytes(data) == Refresh(case["rate_hz"])
    assert bytes(Refresh(case["rate_hz"])) == data


@pytest.mark.parametrize("case", cases("raw_frame"))
def test_raw_frame(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    frame = RawFrame.from_bytes(data)
    assert frame.first_counter_lo == case["first_counter_lo"]
    assert [list(r.values) for r in frame.records] == case["records"]
    for rec, dec in zip(frame.records, case["decoded"], strict=True):
        assert list(rec.mag_counts) == dec["mag_counts"]
        assert list(rec.accel_counts) == dec["accel_counts"]
        assert (None if rec.gyro_counts is None else list(rec.gyro_counts)) == dec["gyro_counts"]
    built = RawFrame(
        case["first_counter_lo"],
        tuple(
            RawRecord(
                tuple(d["mag_counts"]),
                tuple(d["accel_counts"]),
                None if d["gyro_counts"] is None else tuple(d["gyro_counts"]),
            )
            for d in case["decoded"]
        ),
    )
    assert bytes(built) == data
    assert len(data) <= 3 + 2 + 18 * 13  # the largest case fits ATT_MTU 247


@pytest.mark.parametrize("case", cases("accel_frame"))
def test_accel_frame(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    mode = AccelMode[case["mode"]]
    frame = AccelFrame.from_bytes(data, mode)
    assert frame.first_counter == case["first_counter"]
    assert [list(r) for r in frame.records_counts] == case["records_counts"]
    assert [list(v) for v in frame.values] == case["values"]
    assert bytes(AccelFrame.from_values(case["first_counter"], mode, case["values"])) == data
    assert bytes(frame) == data


@pytest.mark.parametrize("case", cases("calibration"))
def test_calibration(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    cal = Calibration.from_bytes(data)
    assert cal.model == case["model"]
    assert list(cal.offset_ut) == case["offset_ut"]
    assert [list(r) for r in cal.soft_iron_inverse] == case["soft_iron_inverse"]
    assert list(cal.soft_iron_six) == case["soft_iron_six"]
    assert cal.field_ut == case["field_ut"]
    assert cal.fit_error_pct == case["fit_error_pct"]
    built = Calibration.from_arrays(
        case["model"],
        case["offset_ut"],
        case["soft_iron_inverse"],
        case["field_ut"],
        case["fit_error_pct"],
    )
    assert bytes(built) == data
    assert crc16_ccitt_false(data[:46]) == case["crc"]
    if case["model"] == 0:
        assert bytes(Calibration.none()) == data


@pytest.mark.parametrize("case", cases("inertial_calibration"))
def test_inertial_calibration(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    cal = InertialCalibration.from_bytes(data)
    assert cal.accel_model == case["accel_model"]
    assert list(cal.accel_bias_mps2) == case["accel_bias_mps2"]
    assert [list(r) for r in cal.accel_scale] == case["accel_scale"]
    assert list(cal.accel_scale_six) == case["accel_scale_six"]
    assert cal.gyro_model == case["gyro_model"]
    assert list(cal.gyro_bias_radps) == case["gyro_bias_radps"]
    built = InertialCalibration.none()
    if case["accel_model"]:
        built = built.with_accel(
            case["accel_bias_mps2"], case["accel_scale"], model=case["accel_model"]
        )
    if case["gyro_model"]:
        built = built.with_gyro(case["gyro_bias_radps"])
    assert bytes(built) == data
    assert crc16_ccitt_false(data[:52]) == case["crc"]
    if not case["accel_model"] and not case["gyro_model"]:
        assert bytes(InertialCalibration.none()) == data


def test_inertial_parts_are_replaced_one_at_a_time() -> None:
    both = InertialCalibration.from_bytes(bytes.fromhex(VECTORS["inertial_calibration"][3]["hex"]))
    new_gyro = both.with_gyro((0.01, 0.02, -0.03))
    assert (new_gyro.accel_model, new_gyro.accel_bias_mps2, new_gyro.accel_scale) == (
        both.accel_model,
        both.accel_bias_mps2,
        both.accel_scale,
    )
    ident = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    new_accel = both.with_accel((0.0, 0.0, 0.0), ident, model=7)
    assert new_accel.gyro_bias_radps == both.gyro_bias_radps and new_accel.gyro_model == 1


@pytest.mark.parametrize("case", cases("status"))
def test_status(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    status = Status(
        protocol_version=case["protocol_version"],
        firmware_version=tuple(case["firmware_version"]),
        serial=case["serial"],
        rate_hz=case["rate_hz"],
        ctrl=Ctrl.from_value(case["ctrl"]),
        calibration_state=CalibrationState(case["calibration_state"]),
        fit_status=case["fit_status"],
        fit_error_pct=case["fit_error_pct"],
        field_ut=case["field_ut"],
        flags=StatusFlags(case["flags"]),
        buffer_count=case["buffer_count"],
        samples_produced=case["samples_produced"],
        samples_dropped=case["samples_dropped"],
    )
    assert Status.from_bytes(data) == status
    assert bytes(status) == data
    assert status.firmware_text == ".".join(map(str, case["firmware_version"]))


@pytest.mark.parametrize("case", cases("command"))
def test_command(case: dict[str, Any]) -> None:
    data = bytes.fromhex(case["hex"])
    assert Command.decode(data) is Command[case["command"]]
    assert bytes(Command[case["command"]]) == data


@pytest.mark.parametrize("case", cases("crc16"))
def test_crc16(case: dict[str, Any]) -> None:
    assert crc16_ccitt_false(bytes.fromhex(case["hex"])) == case["crc"]


@pytest.mark.parametrize("case", cases("advertising"))
def test_advertising(case: dict[str, Any]) -> None:
    data = advertising_data(case["serial"])
    assert data.hex() == case["hex"]
    assert len(data) <= 31
    assert local_name(case["serial"]) == case["name"]
    structures = dict(parse_advertising_data(data))
    assert structures[0x09].decode() == case["name"]


@pytest.mark.parametrize(
    "case",
    [pytest.param(c, id=f"{c['message']}-{c['note']}") for c in VECTORS["invalid"]],
)
def test_invalid(case: dict[str, Any]) -> None:
    decode = DECODERS[case["message"]]
    with pytest.raises(ProtocolError) as info:
        decode(bytes.fromhex(case["hex"]))
    assert info.value.kind is ErrorKind(case["kind"]), str(info.value)
    assert info.value.att_error == case["att_error"]
    assert str(info.value)  # says what was wrong
