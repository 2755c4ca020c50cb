"""Write protocol/vectors.json, the golden vectors of every characteristic value.

Run `python -m protocol.make_vectors` (offline, stdlib only) after a deliberate layout change;
the tests never regenerate it. The bytes here are built byte by byte from PROTOCOL.md, NOT with
protocol.messages, so the vectors are an independent check of the encoders and decoders (and of
the C firmware's packers). Only the CRC comes from protocol.crc, itself checked against the
published CRC-16/CCITT-FALSE check value in the tests.
"""

from __future__ import annotations

import json
import math
import struct
import uuid
from pathlib import Path
from typing import Any

from protocol.crc import crc16_ccitt_false
from protocol.gatt import SERVICE_UUID

VECTORS_PATH = Path(__file__).with_name("vectors.json")

Json = dict[str, Any]


def _u16(v: int) -> bytes:
    return (v & 0xFFFF).to_bytes(2, "little")


def _i16(v: int) -> bytes:
    return v.to_bytes(2, "little", signed=True)


def _u32(v: int) -> bytes:
    return v.to_bytes(4, "little")


def _f32(v: float) -> bytes:
    return struct.pack("<f", v)


def _as_f32(v: float) -> float:
    value: float = struct.unpack("<f", struct.pack("<f", v))[0]
    return value


# ----------------------------------------------------------------------------- compass_data


def heading_case(
    name: str, first_counter: int, decideg: list[int], input_deg: list[float | None] | None = None
) -> Json:
    data = b"".join(
        _u16(d | (((first_counter >> (4 * i)) & 0xF) << 12)) for i, d in enumerate(decideg)
    )
    case: Json = {
        "name": name,
        "hex": data.hex(),
        "first_counter": first_counter,
        "headings_decideg": decideg,
        "headings_deg": [None if d == 0xFFF else d / 10 for d in decideg],
    }
    if input_deg is not None:
        case["encode_from_deg"] = input_deg
    return case


def heading_cases() -> list[Json]:
    inv = 0xFFF
    return [
        heading_case("counter 0, north to south", 0, [0, 1, 450, 900, 1800, 2700, 3598, 3599]),
        heading_case("all invalid, counter 0", 0, [inv] * 8),
        heading_case(
            "counter 0xFFFFFFFF, mixed invalid", 0xFFFFFFFF, [0, inv, 3599, inv, 1, 2, 3, 4]
        ),
        heading_case("counter 0x12345678", 0x12345678, [100, 200, 300, 400, 500, 600, 700, 800]),
        heading_case(
            "encode rounds and wraps: 359.96 -> 0, 359.94 -> 359.9, -0.5 -> 359.5, 720.1 -> 0.1",
            8,
            [0, 3599, 3595, 1, 1234, inv, 0, 900],
            [359.96, 359.94, -0.5, 720.1, 123.44, None, 360.0, 90.0],
        ),
    ]


# ----------------------------------------------------------------------------- compass_ctrl


def ctrl_cases() -> list[Json]:
    out = []
    for value in (0x00, 0x01, 0x03, 0x05, 0x09, 0x11, 0x21, 0x3B, 0x41, 0x53):
        mode = (value >> 2) & 3
        out.append(
            {
                "name": f"ctrl {value:#04x}",
                "hex": bytes((value,)).hex(),
                "streaming": bool(value & 1),
                "filter_on": bool(value & 2),
                "accel_mode": ("OFF", "MPS2", "DEGREES")[mode],
                "raw_on": bool(value & 0x10),
                "gyro_tilt": bool(value & 0x20),
                "fused_tilt": bool(value & 0x40),
                "tilt": ("ACCEL", "GYRO", "FUSED")[(value >> 5) & 3],
            }
        )
    return out


def interval_cases() -> list[Json]:
    return [{"name": f"{r} Hz", "hex": bytes((r,)).hex(), "rate_hz": r} for r in (1, 50, 100, 200)]


def refresh_cases() -> list[Json]:
    return [{"name": f"{r} Hz", "hex": bytes((r,)).hex(), "rate_hz": r} for r in (0, 1, 5, 10)]


# ----------------------------------------------------------------------------- compass_raw

NOT_MEASURED = -32768


def raw_case(name: str, first_counter_lo: int, records: list[list[int]]) -> Json:
    data = _u16(first_counter_lo) + b"".join(_i16(v) for rec in records for v in rec)
    return {
        "name": name,
        "hex": data.hex(),
        "first_counter_lo": first_counter_lo,
        "records": records,
        "decoded": [
            {
                "mag_counts": rec[0:3],
                "accel_counts": rec[3:6],
                "gyro_counts": None if rec[6:9] == [NOT_MEASURED] * 3 else rec[6:9],
            }
            for rec in records
        ],
    }


def raw_cases() -> list[Json]:
    nm = [NOT_MEASURED] * 3
    thirteen = [
        [
            100 * k - 600,
            -50 * k,
            4000 + k,
            -2048 + k,
            17 * k,
            2048 - k,
            *([k, -k, 2 * k] if k % 2 else nm),
        ]
        for k in range(13)
    ]
    return [
        raw_case(
            "one record, gyro not measured, counter 0", 0, [[120, -340, 4500, 0, 0, 1024, *nm]]
        ),
        raw_case(
            "one record, saturated mag, negative counts, gyro on, counter 0xFFFF",
            0xFFFF,
            [[12000, -12000, -1, -8192, 8191, -2048, 32767, -32767, 0]],
        ),
        raw_case("13 records (ATT_MTU 247), counter 0xFFF8 wraps", 0xFFF8, thirteen),
    ]


# ----------------------------------------------------------------------------- compass_accel


def accel_case(name: str, first_counter: int, mode: str, records: list[list[int]]) -> Json:
    data = _u32(first_counter) + b"".join(_i16(v) for rec in records for v in rec)
    return {
        "name": name,
        "hex": data.hex(),
        "first_counter": first_counter,
        "mode": mode,
        "records_counts": records,
        "values": [[v / 100 for v in rec] for rec in records],
    }


def accel_cases() -> list[Json]:
    return [
        accel_case("m/s^2, flat and level, 2 records", 0, "MPS2", [[0, 0, 981], [1, -2, 980]]),
        accel_case(
            "m/s^2, one record, counter 0xFFFFFFFF", 0xFFFFFFFF, "MPS2", [[-32768, 32767, -1]]
        ),
        accel_case(
            "degrees, 2 records: flat, then x up 90", 1000, "DEGREES", [[0, 0, 9000], [9000, 0, 0]]
        ),
        accel_case("degrees, negative angles", 7, "DEGREES", [[-9000, -4512, 1]]),
    ]


# ----------------------------------------------------------------------------- calibration


def calibration_bytes(
    version: int, model: int, offset: list[float], six: list[float], field: float, err: float
) -> bytes:
    body = bytes((version, model)) + b"".join(_f32(v) for v in [*offset, *six, field, err])
    assert len(body) == 46
    return body + _u16(crc16_ccitt_false(body))


def calibration_case(
    name: str, model: int, offset: list[float], matrix: list[list[float]], field: float, err: float
) -> Json:
    offset = [_as_f32(v) for v in offset]
    six = [_as_f32(matrix[i][j]) for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
    field, err = _as_f32(field), _as_f32(err)
    data = calibration_bytes(1, model, offset, six, field, err)
    xx, yy, zz, xy, xz, yz = six
    return {
        "name": name,
        "hex": data.hex(),
        "model": model,
        "offset_ut": offset,
        "soft_iron_inverse": [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]],
        "soft_iron_six": six,
        "field_ut": field,
        "fit_error_pct": err,
        "crc": int.from_bytes(data[46:48], "little"),
    }


def _det(m: list[list[float]]) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def calibration_cases() -> list[Json]:
    ident = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    raw = [[1.043, 0.031, -0.018], [0.031, 0.962, 0.052], [-0.018, 0.052, 1.007]]
    k = _det(raw) ** (-1 / 3)
    real = [[v * k for v in row] for row in raw]
    d = [1.021, 0.968]
    diag = [[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, 1 / (d[0] * d[1])]]
    return [
        calibration_case("none (identity, model 0)", 0, [0.0, 0.0, 0.0], ident, 0.0, 0.0),
        calibration_case("hard iron only (model 4)", 4, [-312.5, 88.25, 1150.0], ident, 52.77, 3.2),
        calibration_case("diagonal (model 7)", 7, [12.3, -45.6, 78.9], diag, 51.9, 1.25),
        calibration_case(
            "full soft iron (model 10)", 10, [-312.47, 88.21, 403.9], real, 52.77, 0.83
        ),
    ]


# ----------------------------------------------------------------------------- inertial calibration

_SIX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def inertial_bytes(
    version: int,
    accel_model: int,
    gyro_model: int,
    accel_bias: list[float],
    scale_six: list[float],
    gyro_bias: list[float],
    reserved: int = 0,
) -> bytes:
    body = bytes((version, accel_model, gyro_model, reserved)) + b"".join(
        _f32(v) for v in [*accel_bias, *scale_six, *gyro_bias]
    )
    assert len(body) == 52
    return body + _u16(crc16_ccitt_false(body))


def inertial_case(
    name: str,
    accel_model: int,
    accel_bias: list[float],
    scale: list[list[float]],
    gyro_model: int,
    gyro_bias: list[float],
) -> Json:
    accel_bias = [_as_f32(v) for v in accel_bias]
    six = [_as_f32(scale[i][j]) for i, j in _SIX]
    gyro_bias = [_as_f32(v) for v in gyro_bias]
    data = inertial_bytes(1, accel_model, gyro_model, accel_bias, six, gyro_bias)
    xx, yy, zz, xy, xz, yz = six
    return {
        "name": name,
        "hex": data.hex(),
        "accel_model": accel_model,
        "accel_bias_mps2": accel_bias,
        "accel_scale": [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]],
        "accel_scale_six": six,
        "gyro_model": gyro_model,
        "gyro_bias_radps": gyro_bias,
        "crc": int.from_bytes(data[52:54], "little"),
    }


def inertial_cases() -> list[Json]:
    ident = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    zero = [0.0, 0.0, 0.0]
    diag = [[1.0082, 0.0, 0.0], [0.0, 0.9931, 0.0], [0.0, 0.0, 1.0047]]
    full = [[1.0082, 0.0031, -0.0042], [0.0031, 0.9931, 0.0017], [-0.0042, 0.0017, 1.0047]]
    gyro = [0.0031, -0.0027, 0.0012]
    return [
        inertial_case("none (both parts model 0)", 0, zero, ident, 0, zero),
        inertial_case("accelerometer only (model 7)", 7, [0.112, -0.064, 0.138], diag, 0, zero),
        inertial_case("gyroscope only", 0, zero, ident, 1, gyro),
        inertial_case("both (accelerometer model 10)", 10, [0.112, -0.064, 0.138], full, 1, gyro),
    ]


def inertial_invalid_cases() -> list[Json]:
    case = inertial_cases()[3]
    bias, six, gyro = case["accel_bias_mps2"], case["accel_scale_six"], case["gyro_bias_radps"]
    good = bytes.fromhex(case["hex"])

    def inv(data: bytes, kind: str, att: int, note: str) -> Json:
        return {
            "message": "inertial_calibration",
            "hex": data.hex(),
            "kind": kind,
            "att_error": att,
            "note": note,
        }

    scaled = list(six)
    scaled[0] = 1.3
    off = list(six)
    off[3] = 0.1
    return [
        inv(good[:53], "length", 0x0D, "53 bytes"),
        inv(good + b"\x00", "length", 0x0D, "55 bytes"),
        inv(good[:52] + bytes((good[52] ^ 0x01, good[53])), "crc", 0x80, "CRC low bit flipped"),
        inv(inertial_bytes(2, 10, 1, bias, six, gyro), "version", 0x80, "layout version 2"),
        inv(inertial_bytes(1, 10, 1, bias, six, gyro, 1), "reserved", 0x80, "reserved byte 1"),
        inv(inertial_bytes(1, 4, 1, bias, six, gyro), "range", 0x80, "accelerometer model 4"),
        inv(inertial_bytes(1, 10, 2, bias, six, gyro), "range", 0x80, "gyroscope model 2"),
        inv(
            inertial_bytes(1, 10, 1, [math.nan, 0.0, 0.0], six, gyro),
            "non_finite",
            0x80,
            "NaN accelerometer bias",
        ),
        inv(
            inertial_bytes(1, 10, 1, [5.0, 0.0, 0.0], six, gyro),
            "implausible",
            0x80,
            "accelerometer bias 5 m/s^2",
        ),
        inv(inertial_bytes(1, 10, 1, bias, scaled, gyro), "implausible", 0x80, "scale xx 1.3"),
        inv(inertial_bytes(1, 10, 1, bias, off, gyro), "implausible", 0x80, "scale xy 0.1"),
        inv(inertial_bytes(1, 7, 1, bias, six, gyro), "implausible", 0x80, "model 7, cross terms"),
        inv(
            inertial_bytes(1, 0, 1, bias, six, gyro),
            "implausible",
            0x80,
            "accelerometer model 0 with a bias",
        ),
        inv(
            inertial_bytes(1, 10, 1, bias, six, [0.6, 0.0, 0.0]),
            "implausible",
            0x80,
            "gyroscope bias 0.6 rad/s",
        ),
        inv(
            inertial_bytes(1, 10, 0, bias, six, gyro),
            "implausible",
            0x80,
            "gyroscope model 0 with a bias",
        ),
    ]


# ----------------------------------------------------------------------------- status


def status_bytes(f: Json) -> bytes:
    fit = 0xFFFF if f["fit_error_pct"] is None else round(f["fit_error_pct"] * 100)
    field = 0xFFFF if f["field_ut"] is None else round(f["field_ut"] * 100)
    return (
        bytes((f["protocol_version"], *f["firmware_version"]))
        + _u32(f["serial"])
        + bytes((f["rate_hz"], f["ctrl"], f["calibration_state"], f["fit_status"]))
        + _u16(fit)
        + _u16(field)
        + _u16(f["flags"])
        + _u16(f["buffer_count"])
        + _u32(f["samples_produced"])
        + _u32(f["samples_dropped"])
    )


def status_cases() -> list[Json]:
    cases: list[Json] = [
        {
            "name": "fresh unit, not calibrated, no fit yet",
            "protocol_version": 1,
            "firmware_version": [1, 0, 0],
            "serial": 0x00000A11,
            "rate_hz": 50,
            "ctrl": 0x00,
            "calibration_state": 0,
            "fit_status": 0,
            "fit_error_pct": None,
            "field_ut": None,
            "flags": 0x0004,
            "buffer_count": 0,
            "samples_produced": 0,
            "samples_dropped": 0,
        },
        {
            "name": "streaming at 200 Hz, stored + runtime, all flags, big counters",
            "protocol_version": 1,
            "firmware_version": [2, 13, 255],
            "serial": 0xFFFFFFFF,
            "rate_hz": 200,
            "ctrl": 0x3B,
            "calibration_state": 3,
            "fit_status": 7,
            "fit_error_pct": 2.37,
            "field_ut": 52.77,
            "flags": 0x003F,
            "buffer_count": 250,
            "samples_produced": 0xFFFFFFFF,
            "samples_dropped": 123456,
        },
        {
            "name": "saturating fixed point: 655.34 is the largest value",
            "protocol_version": 1,
            "firmware_version": [0, 9, 1],
            "serial": 0x12345678,
            "rate_hz": 1,
            "ctrl": 0x01,
            "calibration_state": 1,
            "fit_status": 3,
            "fit_error_pct": 655.34,
            "field_ut": 0.0,
            "flags": 0x0001,
            "buffer_count": 4,
            "samples_produced": 1,
            "samples_dropped": 0,
        },
    ]
    for c in cases:
        c["hex"] = status_bytes(c).hex()
    return cases


# ----------------------------------------------------------------------------- misc


def command_cases() -> list[Json]:
    return [
        {"name": n, "hex": bytes((v,)).hex(), "command": n}
        for n, v in (("COMMIT", 1), ("DISCARD", 2), ("CLEAR", 3))
    ]


def crc_cases() -> list[Json]:
    return [
        {"name": "check string 123456789", "hex": b"123456789".hex(), "crc": 0x29B1},
        {"name": "empty", "hex": "", "crc": 0xFFFF},
        {"name": "one zero byte", "hex": "00", "crc": crc16_ccitt_false(b"\x00")},
        {
            "name": "0..45",
            "hex": bytes(range(46)).hex(),
            "crc": crc16_ccitt_false(bytes(range(46))),
        },
    ]


def advertising_cases() -> list[Json]:
    service_le = uuid.UUID(SERVICE_UUID).bytes[::-1]
    out = []
    for serial in (0x00000A11, 0x1234ABCD, 0, 0xFFFFFFFF):
        name = f"Oloni-{serial & 0xFFFF:04X}"
        data = bytes((17, 0x07)) + service_le + bytes((len(name) + 1, 0x09)) + name.encode()
        out.append({"serial": serial, "name": name, "hex": data.hex()})
    return out


def invalid_cases() -> list[Json]:
    good_head = bytes.fromhex(heading_cases()[0]["hex"])
    cal = calibration_cases()[3]
    offset, six = cal["offset_ut"], cal["soft_iron_six"]
    field, err = cal["field_ut"], cal["fit_error_pct"]
    good_cal = bytes.fromhex(cal["hex"])
    bad_crc = good_cal[:46] + bytes((good_cal[46] ^ 0x01, good_cal[47]))
    status = bytes.fromhex(status_cases()[1]["hex"])
    rec_nm = [1, 2, 3, 4, 5, 6, NOT_MEASURED, NOT_MEASURED, NOT_MEASURED]

    def inv(message: str, data: bytes, kind: str, att: int, note: str) -> Json:
        return {"message": message, "hex": data.hex(), "kind": kind, "att_error": att, "note": note}

    def patch(data: bytes, offset_: int, new: bytes) -> bytes:
        return data[:offset_] + new + data[offset_ + len(new) :]

    def recrc(body: bytes) -> bytes:
        return body[:46] + _u16(crc16_ccitt_false(body[:46]))

    return [
        inv("heading_packet", b"", "length", 0x0D, "empty"),
        inv("heading_packet", good_head[:15], "length", 0x0D, "15 bytes"),
        inv("heading_packet", good_head + b"\x00", "length", 0x0D, "17 bytes"),
        inv("heading_packet", patch(good_head, 0, _u16(3600)), "range", 0x80, "heading word 3600"),
        inv("heading_packet", patch(good_head, 14, _u16(0xFFE)), "range", 0x80, "word 0xFFE"),
        inv("ctrl", b"", "length", 0x0D, "empty"),
        inv("ctrl", b"\x01\x00", "length", 0x0D, "2 bytes"),
        inv("ctrl", b"\x60", "reserved", 0x80, "tilt value 3 (bits 5 and 6)"),
        inv("ctrl", b"\x81", "reserved", 0x80, "bit 7"),
        inv("ctrl", b"\x0d", "reserved", 0x80, "accel mode 3"),
        inv("interval", b"\x00", "range", 0xFF, "0 Hz"),
        inv("interval", b"\xc9", "range", 0xFF, "201 Hz"),
        inv("interval", b"\xff", "range", 0xFF, "255 Hz"),
        inv("interval", b"", "length", 0x0D, "empty"),
        inv("interval", b"\x32\x00", "length", 0x0D, "2 bytes"),
        inv("refresh", b"\x0b", "range", 0xFF, "11 Hz"),
        inv("refresh", b"\xff", "range", 0xFF, "255 Hz"),
        inv("refresh", b"", "length", 0x0D, "empty"),
        inv("raw_frame", b"", "length", 0x0D, "empty"),
        inv("raw_frame", b"\x00\x00", "length", 0x0D, "header only"),
        inv("raw_frame", bytes(19), "length", 0x0D, "19 bytes"),
        inv("raw_frame", bytes(21), "length", 0x0D, "21 bytes"),
        inv(
            "raw_frame",
            _u16(5) + b"".join(_i16(v) for v in [*rec_nm[:6], NOT_MEASURED, 0, NOT_MEASURED]),
            "reserved",
            0x80,
            "gyro -32768 on two axes only",
        ),
        inv("accel_frame_mps2", b"", "length", 0x0D, "empty"),
        inv("accel_frame_mps2", bytes(4), "length", 0x0D, "header only"),
        inv("accel_frame_mps2", bytes(9), "length", 0x0D, "9 bytes"),
        inv("accel_frame_mps2", bytes(13), "length", 0x0D, "13 bytes"),
        inv(
            "accel_frame_degrees",
            _u32(0) + _i16(9001) + _i16(0) + _i16(0),
            "range",
            0x80,
            "90.01 deg",
        ),
        inv("calibration", good_cal[:47], "length", 0x0D, "47 bytes"),
        inv("calibration", good_cal + b"\x00", "length", 0x0D, "49 bytes"),
        inv("calibration", bad_crc, "crc", 0x80, "CRC low bit flipped"),
        inv("calibration", patch(good_cal, 20, b"\x00"), "crc", 0x80, "payload byte changed"),
        inv(
            "calibration",
            calibration_bytes(2, 10, offset, six, field, err),
            "version",
            0x80,
            "layout version 2, CRC good",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 5, offset, six, field, err),
            "range",
            0x80,
            "model 5",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 10, [math.nan, 0.0, 0.0], six, field, err),
            "non_finite",
            0x80,
            "offset x NaN",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 10, offset, six, math.inf, err),
            "non_finite",
            0x80,
            "field +inf",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 10, offset, [2 * v for v in six], field, err),
            "implausible",
            0x80,
            "det(W^-1) = 8",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 10, offset, six, 200.0, err),
            "implausible",
            0x80,
            "field 200 uT",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 4, offset, six, field, err),
            "implausible",
            0x80,
            "model 4 with a non-identity W^-1",
        ),
        inv(
            "calibration",
            calibration_bytes(1, 0, [1.0, 0.0, 0.0], [1, 1, 1, 0, 0, 0], 0.0, 0.0),
            "implausible",
            0x80,
            "model 0 with an offset",
        ),
        inv(
            "calibration",
            recrc(patch(good_cal, 2, _f32(1500.0))),
            "implausible",
            0x80,
            "offset 1500 uT",
        ),
        inv("status", status[:27], "length", 0x0D, "27 bytes"),
        inv("status", status + b"\x00", "length", 0x0D, "29 bytes"),
        inv("status", patch(status, 0, b"\x02"), "version", 0x80, "protocol version 2"),
        inv("status", patch(status, 8, b"\x00"), "range", 0x80, "rate 0"),
        inv("status", patch(status, 9, b"\x7b"), "reserved", 0x80, "ctrl with bit 6"),
        inv("status", patch(status, 10, b"\x04"), "range", 0x80, "calibration state 4"),
        inv("status", patch(status, 16, _u16(0x0040)), "reserved", 0x80, "flag bit 6"),
        inv("command", b"\x00", "range", 0x80, "0"),
        inv("command", b"\x04", "range", 0x80, "4"),
        inv("command", b"", "length", 0x0D, "empty"),
        inv("command", b"\x01\x01", "length", 0x0D, "2 bytes"),
        *inertial_invalid_cases(),
    ]


def build() -> Json:
    return {
        "format": "oloni-compass-golden-vectors",
        "protocol_version": 1,
        "about": "Generated by `python -m protocol.make_vectors` from PROTOCOL.md byte by byte.",
        "heading_packet": heading_cases(),
        "ctrl": ctrl_cases(),
        "interval": interval_cases(),
        "refresh": refresh_cases(),
        "raw_frame": raw_cases(),
        "accel_frame": accel_cases(),
        "calibration": calibration_cases(),
        "inertial_calibration": inertial_cases(),
        "status": status_cases(),
        "command": command_cases(),
        "crc16": crc_cases(),
        "advertising": advertising_cases(),
        "invalid": invalid_cases(),
    }


def main() -> None:
    VECTORS_PATH.write_text(json.dumps(build(), indent=1) + "\n", encoding="ascii")


if __name__ == "__main__":
    main()
