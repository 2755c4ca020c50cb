"""ctypes loader of the firmware compass module (firmware_sim/c, built by the package build).

This is the ONE place that declares the C library's ctypes signatures and mirrors its structs.
At import it loads ``firmware_sim/_compass_native.so`` (``.dylib`` on macOS, ``.dll`` on
Windows: `LIBRARY_FILENAME`, the name setup.py builds), checks ``compass_abi_version()`` and
the size of every struct crossing the boundary, and raises `FirmwareError` on any mismatch.

It owns `FirmwareCompass` (one compass state, owned by Python memory, driven sample by sample
or in batches), the pure packers the protocol tests compare with golden vectors, and a few pure
helpers the tests use (Butterworth coefficients, buffer cell index, hard-iron fit, register
table). Nothing here is thread-safe: a `FirmwareCompass` is called from one thread at a time
(the emulated unit's asyncio loop, a replay, or a test). The C code never reads a clock; the
wrapper keeps the sample counter that the C update takes as its time argument.

Frame and units: device x forward, y left, z up; the accelerometer reports specific force
(flat: +1 g on z). Inputs are sensor counts (mag 0.1 uT, accel 1/2048 g, gyro 1/64 deg/s, see
protocol.scales); outputs are degrees and microtesla.
"""

from __future__ import annotations

import ctypes
import enum
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from protocol.control import TILT_MODE_NAMES, TiltMode
from protocol.gatt import HEADING_INVALID, HEADINGS_PER_PACKET, RATE_MAX_HZ, RATE_MIN_HZ
from protocol.messages import (
    ACCEL_HEADER_LENGTH,
    ACCEL_RECORD_LENGTH,
    HEADING_COUNTS_PER_TURN,
    HEADING_PACKET_LENGTH,
    RAW_HEADER_LENGTH,
    RAW_RECORD_LENGTH,
)

__all__ = [
    "ABI_VERSION",
    "ALL_DIRECTIONS_MASK",
    "FIT_MIN_SAMPLES",
    "SAVED_REGISTERS",
    "TILT_MODES",
    "BatchOutput",
    "Biquad",
    "CalibrationState",
    "CompassDiagnostics",
    "CompassOutput",
    "FirmwareCompass",
    "FirmwareError",
    "FitResult",
    "FitStatus",
    "RegisterBus",
    "SampleStatus",
    "butterworth",
    "cell_index",
    "crc16",
    "fit_hard_iron",
    "fxas21002_odr_code",
    "fxos8700_odr_code",
    "pack_accel_frame",
    "pack_heading_packet",
    "pack_raw_frame",
]

_log = logging.getLogger(__name__)

ABI_VERSION = 6  # must equal COMPASS_ABI_VERSION in firmware_sim/c/compass.h
_CELLS = 7  # 7x7x7 measurement buffer (compass_buffer.h COMPASS_CELLS_PER_AXIS)
_FIFO_LEN = HEADINGS_PER_PACKET
_PACKET_LEN = HEADING_PACKET_LENGTH
_RAW_RECORD_FIELDS = RAW_RECORD_LENGTH // 2  # int16 values per record
_ACCEL_RECORD_FIELDS = ACCEL_RECORD_LENGTH // 2
_HEADING_MAX_DECIDEG = HEADING_COUNTS_PER_TURN - 1
_TIMESTAMP_MODULUS = 1 << 31  # the C buffer keeps 31-bit timestamps
_FIT_MAX_SAMPLES = 65535  # COMPASS_FIT_MAX_SAMPLES
#: COMPASS_FIT_MIN_SAMPLES: distinct buffer cells before a runtime fit is attempted.
FIT_MIN_SAMPLES = 24
#: CompassDiagnostics.directions_mask with all six axis directions covered (bit 2a: axis a
#: pointed down, 2a+1: up; COMPASS_FIT_MIN_DIRECTIONS = 6), which every runtime fit needs.
ALL_DIRECTIONS_MASK = (1 << 6) - 1
_INT16_MIN, _INT16_MAX = -32768, 32767


class FirmwareError(Exception):
    """Bad argument, bad rate, C status error or library/ABI mismatch (the message says which)."""


class FitStatus(enum.IntEnum):
    """compass_fit_status_t: outcome of the last runtime hard-iron fit attempt."""

    NOT_RUN = 0
    OK = 1
    TOO_FEW = 2
    CLUSTERED = 3
    SINGULAR = 4
    FIELD_IMPLAUSIBLE = 5
    ERROR_TOO_HIGH = 6
    WORSE_THAN_CURRENT = 7


class CalibrationState(enum.IntEnum):
    """compass_cal_state_t."""

    NONE = 0
    RUNTIME = 1
    STORED = 2
    STORED_AND_RUNTIME = 3


class SampleStatus(enum.IntEnum):
    """compass_sample_status_t: why a sample has no valid heading."""

    OK = 0
    NOT_CALIBRATED = 1
    SATURATED = 2
    NO_GRAVITY = 3
    NO_FIELD = 4


class _Status(enum.IntEnum):
    """compass_status_t."""

    OK = 0
    ERR_NULL = 1
    ERR_RATE = 2
    ERR_CUTOFF = 3
    ERR_TILT_MODE = 4
    ERR_NOT_RUNNING = 5
    ERR_RUNNING = 6
    ERR_CALIBRATION = 7
    ERR_RANGE = 8
    ERR_INTERVAL = 9


_STATUS_TEXT = {
    _Status.ERR_NULL: "a required pointer was NULL",
    _Status.ERR_RATE: "rate outside 1..200 Hz",
    _Status.ERR_CUTOFF: "low-pass cutoff must be finite and >= 0 (0 = default)",
    _Status.ERR_TILT_MODE: "unknown tilt mode",
    _Status.ERR_NOT_RUNNING: "the compass is not running (call start())",
    _Status.ERR_RUNNING: "the compass is already running",
    _Status.ERR_CALIBRATION: "stored calibration not finite, out of range or singular",
    _Status.ERR_RANGE: "argument out of range",
    _Status.ERR_INTERVAL: "recalibration interval must be at least one sample",
}


# ---- C structs (mirrors of compass*.h; sizes checked against the library at import) ---------
class _Settings(ctypes.Structure):
    _fields_ = (
        ("rate_hz", ctypes.c_uint16),
        ("filter_on", ctypes.c_uint8),
        ("tilt_mode", ctypes.c_uint8),
        ("cutoff_hz", ctypes.c_float),
        ("recal_interval_samples", ctypes.c_uint32),
        ("runtime_fit_on", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 3),
    )


class _Output(ctypes.Structure):
    _fields_ = (
        ("heading_deg", ctypes.c_float),
        ("roll_deg", ctypes.c_float),
        ("pitch_deg", ctypes.c_float),
        ("field_ut", ctypes.c_float),
        ("fit_error_pct", ctypes.c_float),
        ("counter", ctypes.c_uint32),
        ("heading_decideg", ctypes.c_uint16),
        ("heading_valid", ctypes.c_uint8),
        ("calibrated", ctypes.c_uint8),
        ("saturated", ctypes.c_uint8),
        ("packet_ready", ctypes.c_uint8),
        ("sample_status", ctypes.c_uint8),
        ("fit_status", ctypes.c_uint8),
        ("packet", ctypes.c_uint8 * _PACKET_LEN),
    )


class _Diagnostics(ctypes.Structure):
    _fields_ = (
        ("fit_error_pct", ctypes.c_float),
        ("field_ut", ctypes.c_float),
        ("hard_iron_ut", ctypes.c_float * 3),
        ("dip_deg", ctypes.c_float),
        ("last_field_ut", ctypes.c_float),
        ("samples_produced", ctypes.c_uint32),
        ("fit_samples", ctypes.c_uint32),
        ("fits_accepted", ctypes.c_uint32),
        ("fit_attempts", ctypes.c_uint32),
        ("buffer_count", ctypes.c_uint16),
        ("rate_hz", ctypes.c_uint16),
        ("calibration_state", ctypes.c_uint8),
        ("fit_status", ctypes.c_uint8),
        ("saturation_seen", ctypes.c_uint8),
        ("running", ctypes.c_uint8),
        ("filter_on", ctypes.c_uint8),
        ("tilt_mode", ctypes.c_uint8),
        ("runtime_fit_on", ctypes.c_uint8),
        ("directions_mask", ctypes.c_uint8),
    )


class _FitResult(ctypes.Structure):
    _fields_ = (
        ("hard_iron_ut", ctypes.c_float * 3),
        ("field_ut", ctypes.c_float),
        ("fit_error_pct", ctypes.c_float),
        ("spread", ctypes.c_float),
        ("n_samples", ctypes.c_uint32),
        ("status", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 3),
    )


class _Biquad(ctypes.Structure):
    _fields_ = (
        ("b0", ctypes.c_float),
        ("b1", ctypes.c_float),
        ("b2", ctypes.c_float),
        ("a1", ctypes.c_float),
        ("a2", ctypes.c_float),
    )


_READ_FN = ctypes.CFUNCTYPE(ctypes.c_uint8, ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint8)
_WRITE_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint8, ctypes.c_uint8)


class _Bus(ctypes.Structure):
    _fields_ = (("read", _READ_FN), ("write", _WRITE_FN), ("ctx", ctypes.c_void_p))


def _output_dtype() -> np.dtype[Any]:
    names, formats, offsets = [], [], []
    kinds = {
        ctypes.c_float: "<f4",
        ctypes.c_uint32: "<u4",
        ctypes.c_uint16: "<u2",
        ctypes.c_uint8: "u1",
    }
    for name, ctype in _Output._fields_:
        names.append(name)
        formats.append(("u1", (_PACKET_LEN,)) if name == "packet" else kinds[ctype])
        offsets.append(getattr(_Output, name).offset)
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": ctypes.sizeof(_Output)}
    )


# ---- loading ------------------------------------------------------------------------------------
#: The compiled library's file name. Plain C without the Python C API, so no Python version in
#: it: one wheel per platform serves every supported Python (setup.py builds it under this name).
_LIBRARY_SUFFIX = {"win32": ".dll", "darwin": ".dylib"}.get(sys.platform, ".so")
LIBRARY_FILENAME = "_compass_native" + _LIBRARY_SUFFIX
# The build puts the library at the top of the firmware_sim package (setup.py).
PACKAGE_DIR = Path(__file__).resolve().parent.parent


def _find_library(
    package_dir: Path | None = None, search_path: Sequence[str] | None = None
) -> Path:
    """The compiled library: at the top of the firmware_sim package first (an installed package, or
    a checkout
    with an editable install), else the first ``firmware_sim/`` on `search_path` (default
    sys.path) that has one: this module was then imported from a source folder that shadows
    the installed package (``python -m firmware_sim`` run in the repository root). Raises
    `FirmwareError` naming every place it looked."""
    here = (package_dir or PACKAGE_DIR).resolve()
    looked = [here]
    if (here / LIBRARY_FILENAME).is_file():
        return here / LIBRARY_FILENAME
    for entry in sys.path if search_path is None else search_path:
        folder = (Path(entry or ".") / "firmware_sim").resolve()
        if folder in looked:
            continue
        looked.append(folder)
        if (folder / LIBRARY_FILENAME).is_file():
            _log.warning(
                "firmware_sim was imported from %s, which has no %s (a source checkout?); "
                "using the installed one in %s",
                here,
                LIBRARY_FILENAME,
                folder,
            )
            return folder / LIBRARY_FILENAME
    raise FirmwareError(
        f"compiled compass library {LIBRARY_FILENAME} not found; looked in "
        f"{', '.join(str(p) for p in looked)}. In a source checkout build it with "
        "`pip install -e .`; to use an installed package, run from a directory without a "
        "firmware_sim/ folder"
    )


_I16P = ctypes.POINTER(ctypes.c_int16)
_I32P = ctypes.POINTER(ctypes.c_int32)
_U8P = ctypes.POINTER(ctypes.c_uint8)
_U16P = ctypes.POINTER(ctypes.c_uint16)
_FP = ctypes.POINTER(ctypes.c_float)
_BUSP = ctypes.POINTER(_Bus)
_OUTP = ctypes.POINTER(_Output)
_S = ctypes.c_int  # compass_status_t

_SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "compass_abi_version": (ctypes.c_uint32, []),
    "compass_sizeof_state": (ctypes.c_size_t, []),
    "compass_sizeof_settings": (ctypes.c_size_t, []),
    "compass_sizeof_output": (ctypes.c_size_t, []),
    "compass_sizeof_diagnostics": (ctypes.c_size_t, []),
    "compass_sizeof_fit_result": (ctypes.c_size_t, []),
    "compass_sizeof_biquad": (ctypes.c_size_t, []),
    "compass_sizeof_bus": (ctypes.c_size_t, []),
    "compass_layout_probe": (
        None,
        [
            _OUTP,
            ctypes.POINTER(_Diagnostics),
            ctypes.POINTER(_FitResult),
            ctypes.POINTER(_Settings),
        ],
    ),
    "compass_settings_default": (None, [ctypes.POINTER(_Settings)]),
    "compass_init": (_S, [ctypes.c_void_p, ctypes.POINTER(_Settings)]),
    "compass_start": (_S, [ctypes.c_void_p, _BUSP]),
    "compass_stop": (_S, [ctypes.c_void_p, _BUSP]),
    "compass_set_rate": (_S, [ctypes.c_void_p, ctypes.c_uint16, _BUSP]),
    "compass_set_filter": (_S, [ctypes.c_void_p, ctypes.c_uint8]),
    "compass_set_tilt_mode": (_S, [ctypes.c_void_p, ctypes.c_uint8, _BUSP]),
    "compass_set_cutoff": (_S, [ctypes.c_void_p, ctypes.c_float]),
    "compass_set_recal_interval": (_S, [ctypes.c_void_p, ctypes.c_uint32]),
    "compass_set_runtime_fit": (_S, [ctypes.c_void_p, ctypes.c_uint8]),
    "compass_set_stored_calibration": (_S, [ctypes.c_void_p, _FP, _FP]),
    "compass_clear_stored_calibration": (_S, [ctypes.c_void_p]),
    "compass_set_inertial_calibration": (_S, [ctypes.c_void_p, _FP, _FP, _FP]),
    "compass_update": (_S, [ctypes.c_void_p, _I16P, _I16P, _I16P, ctypes.c_uint32, _OUTP]),
    "compass_update_batch": (
        _S,
        [ctypes.c_void_p, _I16P, _I16P, _I16P, ctypes.c_uint32, ctypes.c_size_t, _OUTP],
    ),
    "compass_background_update": (_S, [ctypes.c_void_p, _I16P, _I16P, ctypes.c_uint32]),
    "compass_get_diagnostics": (_S, [ctypes.c_void_p, ctypes.POINTER(_Diagnostics)]),
    "compass_saved_register": (_S, [ctypes.c_size_t, _U8P, _U8P]),
    "compass_fxos8700_odr_code": (ctypes.c_uint8, [ctypes.c_uint16]),
    "compass_fxas21002_odr_code": (ctypes.c_uint8, [ctypes.c_uint16]),
    "compass_butterworth": (_S, [ctypes.c_float, ctypes.c_float, ctypes.POINTER(_Biquad)]),
    "compass_cell_index": (_S, [_I16P, _U8P]),
    "compass_fit_hard_iron": (_S, [_I16P, ctypes.c_size_t, ctypes.POINTER(_FitResult)]),
    "compass_debug_buffer": (_S, [ctypes.c_void_p, _I16P, _I32P]),
    "compass_debug_buffer_insert": (_S, [ctypes.c_void_p, _U8P, _I16P, ctypes.c_uint32]),
    "compass_pack_heading_packet": (None, [_U16P, ctypes.c_uint32, _U8P]),
    "compass_pack_raw_frame": (
        ctypes.c_size_t,
        [ctypes.c_uint16, _I16P, ctypes.c_size_t, _U8P, ctypes.c_size_t],
    ),
    "compass_pack_accel_frame": (
        ctypes.c_size_t,
        [ctypes.c_uint32, _I16P, ctypes.c_size_t, _U8P, ctypes.c_size_t],
    ),
    "compass_crc16": (ctypes.c_uint16, [_U8P, ctypes.c_size_t]),
}


_PROBE: dict[type[ctypes.Structure], dict[str, Any]] = {
    _Output: {
        "heading_deg": 1.5,
        "roll_deg": 2.5,
        "pitch_deg": 3.5,
        "field_ut": 4.5,
        "fit_error_pct": 5.5,
        "counter": 0x01020304,
        "heading_decideg": 0x0506,
        "heading_valid": 7,
        "calibrated": 8,
        "saturated": 9,
        "packet_ready": 10,
        "sample_status": 11,
        "fit_status": 12,
        "packet": list(range(100, 100 + _PACKET_LEN)),
    },
    _Diagnostics: {
        "fit_error_pct": 1.5,
        "field_ut": 2.5,
        "hard_iron_ut": [3.5, 4.5, 5.5],
        "dip_deg": 6.5,
        "last_field_ut": 7.5,
        "samples_produced": 0x01020304,
        "fit_samples": 0x05060708,
        "fits_accepted": 0x090A0B0C,
        "fit_attempts": 0x0D0E0F10,
        "buffer_count": 0x1112,
        "rate_hz": 0x1314,
        "calibration_state": 21,
        "fit_status": 22,
        "saturation_seen": 23,
        "running": 24,
        "filter_on": 25,
        "tilt_mode": 26,
        "runtime_fit_on": 27,
        "directions_mask": 28,
    },
    _FitResult: {
        "hard_iron_ut": [1.5, 2.5, 3.5],
        "field_ut": 4.5,
        "fit_error_pct": 5.5,
        "spread": 6.5,
        "n_samples": 0x01020304,
        "status": 7,
    },
    _Settings: {
        "rate_hz": 0x0102,
        "filter_on": 3,
        "tilt_mode": 4,
        "cutoff_hz": 5.5,
        "recal_interval_samples": 0x06070809,
        "runtime_fit_on": 10,
    },
}


def _check_layout(lib: ctypes.CDLL, path: Path) -> None:
    """Every mirrored field reads back the value compass_layout_probe() wrote in C."""
    structs = {cls: cls() for cls in _PROBE}
    lib.compass_layout_probe(*(ctypes.byref(structs[cls]) for cls in _PROBE))
    for cls, expected in _PROBE.items():
        for name, value in expected.items():
            got = getattr(structs[cls], name)
            got = list(got) if isinstance(value, list) else got
            if got != value:
                raise FirmwareError(
                    f"field {cls.__name__}.{name} reads {got!r}, C wrote {value!r} ({path}): "
                    "the ctypes mirror in native.py disagrees with compass.h"
                )


def _load() -> ctypes.CDLL:
    path = _find_library()
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise FirmwareError(f"cannot load compass library {path}: {exc}") from exc
    for name, (restype, argtypes) in _SIGNATURES.items():
        try:
            fn = getattr(lib, name)
        except AttributeError as exc:
            raise FirmwareError(
                f"compass library {path} has no {name}: stale build or built without "
                "USE_COMPASS; rebuild with `pip install -e .`"
            ) from exc
        fn.restype = restype
        fn.argtypes = argtypes
    abi = lib.compass_abi_version()
    if abi != ABI_VERSION:
        raise FirmwareError(
            f"compass library ABI version {abi} != {ABI_VERSION} expected by native.py ({path}); "
            "rebuild with `pip install -e .` or update native.py"
        )
    for cname, struct in (
        ("settings", _Settings),
        ("output", _Output),
        ("diagnostics", _Diagnostics),
        ("fit_result", _FitResult),
        ("biquad", _Biquad),
        ("bus", _Bus),
    ):
        c_size = getattr(lib, f"compass_sizeof_{cname}")()
        if c_size != ctypes.sizeof(struct):
            raise FirmwareError(
                f"struct compass_{cname}_t is {c_size} bytes in {path} but "
                f"{ctypes.sizeof(struct)} in native.py: layouts disagree, fix native.py"
            )
    _check_layout(lib, path)
    state_size = lib.compass_sizeof_state()
    if not 1024 <= state_size <= 65536:
        raise FirmwareError(f"implausible compass_state_t size {state_size} in {path}")
    return lib


_lib = _load()
_STATE_SIZE: int = _lib.compass_sizeof_state()
_OUTPUT_DTYPE = _output_dtype()


def _check(status: int, what: str) -> None:
    if status != _Status.OK:
        try:
            text = _STATUS_TEXT[_Status(status)]
        except (ValueError, KeyError):
            text = f"unknown status {status}"
        raise FirmwareError(f"{what}: {text}")


def _saved_registers() -> tuple[tuple[int, int], ...]:
    table = []
    for i in range(64):
        dev, reg = ctypes.c_uint8(), ctypes.c_uint8()
        if _lib.compass_saved_register(i, ctypes.byref(dev), ctypes.byref(reg)) != _Status.OK:
            break
        table.append((dev.value, reg.value))
    return tuple(table)


SAVED_REGISTERS: tuple[tuple[int, int], ...] = _saved_registers()
"""(device 7-bit address, register) of every control register start() saves and stop() restores."""


# ---- public data types -------------------------------------------------------------------------
class RegisterBus(Protocol):
    """Register access to the sensors (the emulator's register file, or a fake in tests)."""

    def read_register(self, device: int, address: int) -> int: ...

    def write_register(self, device: int, address: int, value: int) -> None: ...


@dataclass(frozen=True)
class CompassOutput:
    """One sample's result. heading_deg is nan when heading_valid is False."""

    heading_deg: float
    roll_deg: float
    pitch_deg: float
    heading_valid: bool
    calibrated: bool
    saturated: bool
    packet: bytes | None  # the 16-byte compass_data packet when this sample filled the FIFO
    heading_decideg: int = HEADING_INVALID  # as sent on compass_data (0xFFF: invalid)
    field_ut: float = math.nan  # |Bc| of this sample after calibration
    fit_error_pct: float = 0.0  # of the calibration in use
    counter: int = 0  # sample counter (0 at start)
    status: SampleStatus = SampleStatus.OK
    fit_status: FitStatus = FitStatus.NOT_RUN


@dataclass(frozen=True)
class BatchOutput:
    """Per-sample arrays of a batch update (length N) and the packets the FIFO emitted."""

    heading_deg: npt.NDArray[np.float64]  # nan where invalid
    roll_deg: npt.NDArray[np.float64]
    pitch_deg: npt.NDArray[np.float64]
    heading_valid: npt.NDArray[np.bool_]
    calibrated: npt.NDArray[np.bool_]
    fit_error_pct: npt.NDArray[np.float64]
    field_ut: npt.NDArray[np.float64]
    packets: list[bytes]
    heading_decideg: npt.NDArray[np.uint16]
    saturated: npt.NDArray[np.bool_]
    status: npt.NDArray[np.uint8]  # SampleStatus values
    fit_status: npt.NDArray[np.uint8]  # FitStatus values
    counter: npt.NDArray[np.uint32]
    packet_sample_index: npt.NDArray[np.intp]  # index of the sample that completed each packet


@dataclass(frozen=True)
class CompassDiagnostics:
    calibration_state: CalibrationState
    fit_status: FitStatus  # last attempt
    fit_error_pct: float  # of the runtime fit in use
    field_ut: float  # fitted field magnitude (runtime fit), uT
    hard_iron_ut: tuple[float, float, float]  # runtime hard iron (after the stored calibration)
    buffer_count: int
    dip_deg: float  # field below the horizontal, last sample
    saturation_seen: bool  # since start
    samples_produced: int  # since start
    last_field_ut: float = 0.0
    fit_samples: int = 0
    fits_accepted: int = 0
    fit_attempts: int = 0
    running: bool = False
    rate_hz: int = 0
    runtime_fit: bool = True
    #: axis directions the buffer covers (bit 2a: axis a pointed down, 2a+1: up;
    #: ALL_DIRECTIONS_MASK = all six, which every runtime fit needs)
    directions_mask: int = 0


@dataclass(frozen=True)
class FitResult:
    status: FitStatus
    hard_iron_ut: tuple[float, float, float]
    field_ut: float
    fit_error_pct: float
    spread: float
    n_samples: int


@dataclass(frozen=True)
class Biquad:
    """y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] + a1 y[k-1] + a2 y[k-2] (docs/algorithm.md §6.1)."""

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float


# ---- input conversion -------------------------------------------------------------------------
def _as_counts(values: Any, what: str, fields: int) -> npt.NDArray[np.int16]:
    """(N, fields) or (fields,) numbers -> C-contiguous int16 (N, fields); FirmwareError if bad."""
    try:
        arr = np.asarray(values)
    except (TypeError, ValueError) as exc:
        raise FirmwareError(f"{what}: not an array of numbers ({exc})") from exc
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] != fields:
        raise FirmwareError(f"{what}: expected shape (N, {fields}), got {np.shape(values)}")
    if arr.dtype.kind not in "iufb":
        raise FirmwareError(f"{what}: counts must be numbers, got dtype {arr.dtype}")
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all():
            raise FirmwareError(f"{what}: counts must be finite (NaN or inf given)")
        if (arr != np.round(arr)).any():
            raise FirmwareError(f"{what}: counts must be whole numbers")
    if arr.size and (arr.min() < _INT16_MIN or arr.max() > _INT16_MAX):
        raise FirmwareError(f"{what}: counts outside the int16 range")
    return np.ascontiguousarray(arr, dtype=np.int16)


def _i16p(arr: npt.NDArray[np.int16]) -> Any:
    return arr.ctypes.data_as(_I16P)


class _BusAdapter:
    """Wraps a RegisterBus in the C hooks; remembers a Python exception to re-raise."""

    def __init__(self, bus: RegisterBus) -> None:
        self._bus = bus
        self.error: BaseException | None = None
        self._read = _READ_FN(self._on_read)
        self._write = _WRITE_FN(self._on_write)
        self.struct = _Bus(self._read, self._write, None)

    def _on_read(self, _ctx: int | None, device: int, address: int) -> int:
        try:
            value = int(self._bus.read_register(device, address))
            if not 0 <= value <= 0xFF:
                raise FirmwareError(f"register bus returned {value} for {device:#x}:{address:#x}")
            return value
        except BaseException as exc:  # noqa: BLE001 - never into C: re-raised after the call
            self.error = self.error or exc
            return 0

    def _on_write(self, _ctx: int | None, device: int, address: int, value: int) -> None:
        try:
            self._bus.write_register(device, address, value)
        except BaseException as exc:  # noqa: BLE001 - as in _on_read
            self.error = self.error or exc

    def raise_pending(self) -> None:
        if self.error is not None:
            raise self.error


_TILT_MODES = {m.label: int(m) for m in TiltMode}  # compass_tilt_mode_t
#: The tilt modes the firmware offers, by name (benchmarks enumerate them).
TILT_MODES: tuple[str, ...] = tuple(_TILT_MODES)


class FirmwareCompass:
    """One firmware compass (the C state) driven from Python.

    Constructed running (started without a register bus), so `update` works at once; `start`
    restarts it (through the bus when given: saves the sensor registers and writes the compass
    settings), `stop` restores the registers. The stored calibration and an accepted runtime
    hard-iron fit survive a restart; buffer, filter, FIFO and the sample counter do not.
    `first_timestamp` starts the buffer's time counter anywhere (tests: near INT32_MAX).
    `runtime_fit=False` switches the runtime hard-iron fit off (only a stored calibration
    applies; without one, headings stay invalid, as on the unit).
    """

    def __init__(
        self,
        *,
        rate_hz: int = 50,
        filter_on: bool = True,
        tilt: str = "accel",
        cutoff_hz: float | None = None,
        recal_interval_s: float = 60.0,
        first_timestamp: int = 0,
        runtime_fit: bool = True,
    ) -> None:
        _check_rate(rate_hz)
        mode = _tilt_code(tilt)
        if cutoff_hz is not None and not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise FirmwareError(f"cutoff_hz must be a finite number > 0 (or None), got {cutoff_hz}")
        self._recal_interval_s = _check_interval(recal_interval_s)
        self._state = (ctypes.c_uint64 * ((_STATE_SIZE + 7) // 8))()
        settings = _Settings()
        _lib.compass_settings_default(ctypes.byref(settings))
        settings.rate_hz = rate_hz
        settings.filter_on = 1 if filter_on else 0
        settings.tilt_mode = mode
        settings.cutoff_hz = 0.0 if cutoff_hz is None else cutoff_hz
        settings.recal_interval_samples = self._interval_samples(rate_hz)
        settings.runtime_fit_on = 1 if runtime_fit else 0
        _check(_lib.compass_init(self._state, ctypes.byref(settings)), "compass init")
        self._bus: RegisterBus | None = None
        self._timestamp = int(first_timestamp) % _TIMESTAMP_MODULUS
        self._out = _Output()
        self._mag = (ctypes.c_int16 * 3)()
        self._accel = (ctypes.c_int16 * 3)()
        self._gyro = (ctypes.c_int16 * 3)()
        self._running = False
        self.start()

    # -- settings --
    @property
    def rate_hz(self) -> int:
        return int(self._diag().rate_hz)

    @property
    def filter_on(self) -> bool:
        return bool(self._diag().filter_on)

    @property
    def tilt(self) -> str:
        return TiltMode(self._diag().tilt_mode).label

    @property
    def running(self) -> bool:
        return self._running

    def _interval_samples(self, rate_hz: int) -> int:
        return max(1, round(self._recal_interval_s * rate_hz))

    def _call_with_bus(self, bus: RegisterBus | None, what: str, fn: Any, *args: Any) -> None:
        adapter = _BusAdapter(bus) if bus is not None else None
        ptr = ctypes.byref(adapter.struct) if adapter is not None else None
        status = fn(self._state, *args, ptr)
        if adapter is not None:
            adapter.raise_pending()
        _check(status, what)

    def start(self, bus: RegisterBus | None = None) -> None:
        """(Re)start: restores through the previous bus if running, then saves and configures."""
        if self._running:
            self.stop()
        self._call_with_bus(bus, "compass start", _lib.compass_start)
        self._bus = bus
        self._running = True

    def stop(self, bus: RegisterBus | None = None) -> None:
        """Stop; the registers saved at start are restored through bus (default: start's bus)."""
        if not self._running:
            return
        use = bus if bus is not None else self._bus
        self._running = False
        self._bus = None
        self._call_with_bus(use, "compass stop", _lib.compass_stop)

    def set_rate(self, rate_hz: int) -> None:
        """New rate 1..200 Hz: stop + start (buffer, filter, FIFO, counter restart)."""
        _check_rate(rate_hz)
        self._call_with_bus(self._bus, "set rate", _lib.compass_set_rate, rate_hz)
        _check(
            _lib.compass_set_recal_interval(self._state, self._interval_samples(rate_hz)),
            "set recal interval",
        )

    def set_filter(self, on: bool) -> None:
        _check(_lib.compass_set_filter(self._state, 1 if on else 0), "set filter")

    def set_tilt(self, tilt: str) -> None:
        """ "accel" (accelerometer tilt), "gyro" (gyro-aided complementary tilt) or "fused"
        (the orientation filter: gyroscope + accelerometer + calibrated magnetometer)."""
        self._call_with_bus(self._bus, "set tilt", _lib.compass_set_tilt_mode, _tilt_code(tilt))

    def set_cutoff(self, cutoff_hz: float | None) -> None:
        """Low-pass cutoff in Hz (None: default); restarts the filter."""
        if cutoff_hz is not None and not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise FirmwareError(f"cutoff_hz must be a finite number > 0 (or None), got {cutoff_hz}")
        _check(
            _lib.compass_set_cutoff(self._state, 0.0 if cutoff_hz is None else cutoff_hz),
            "set cutoff",
        )

    def set_recal_interval(self, recal_interval_s: float) -> None:
        self._recal_interval_s = _check_interval(recal_interval_s)
        _check(
            _lib.compass_set_recal_interval(self._state, self._interval_samples(self.rate_hz)),
            "set recal interval",
        )

    def set_runtime_fit(self, on: bool) -> None:
        """Runtime hard-iron fit on (default) or off (off: only the stored calibration applies)."""
        _check(_lib.compass_set_runtime_fit(self._state, 1 if on else 0), "set runtime fit")

    def set_stored_calibration(self, offset_ut: Any, soft_iron_inverse: Any) -> None:
        """Bc = W^-1 (Br - V): offset V (3,) uT, W^-1 (3, 3). Restarts buffer, fit and filter."""
        try:
            v = np.asarray(offset_ut, dtype=np.float64)
            w = np.asarray(soft_iron_inverse, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise FirmwareError(f"stored calibration: not numbers ({exc})") from exc
        if v.shape != (3,) or w.shape != (3, 3):
            raise FirmwareError(
                f"stored calibration: offset must be (3,) and W^-1 (3, 3), got {v.shape}, {w.shape}"
            )
        if not (np.isfinite(v).all() and np.isfinite(w).all()):
            raise FirmwareError("stored calibration: values must be finite")
        cv = (ctypes.c_float * 3)(*v.tolist())
        cw = (ctypes.c_float * 9)(*w.reshape(9).tolist())
        _check(_lib.compass_set_stored_calibration(self._state, cv, cw), "stored calibration")

    def clear_stored_calibration(self) -> None:
        _check(_lib.compass_clear_stored_calibration(self._state), "clear stored calibration")

    def set_inertial_calibration(
        self,
        accel_bias_mps2: Any = None,
        accel_scale: Any = None,
        gyro_bias_radps: Any = None,
    ) -> None:
        """The stored inertial calibration: accelerometer ``a = S (a_raw - b)`` (bias (3,) m/s^2
        and S (3, 3), both or neither), gyroscope ``w = w_raw - b`` (bias (3,) rad/s). None:
        that part is off. Applied before tilt and fusion; restarts the tilt filter and the
        fused orientation."""
        if (accel_bias_mps2 is None) != (accel_scale is None):
            raise FirmwareError("inertial calibration: accelerometer bias and scale go together")
        parts: list[Any] = []
        for value, shape, what in (
            (accel_bias_mps2, (3,), "accelerometer bias"),
            (accel_scale, (3, 3), "accelerometer scale"),
            (gyro_bias_radps, (3,), "gyroscope bias"),
        ):
            if value is None:
                parts.append(None)
                continue
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise FirmwareError(f"inertial calibration: {what}: not numbers ({exc})") from exc
            if arr.shape != shape:
                raise FirmwareError(
                    f"inertial calibration: {what} must have shape {shape}, got {arr.shape}"
                )
            if not np.isfinite(arr).all():
                raise FirmwareError(f"inertial calibration: {what} must be finite")
            flat = arr.reshape(-1).tolist()
            parts.append((ctypes.c_float * len(flat))(*flat))
        _check(_lib.compass_set_inertial_calibration(self._state, *parts), "inertial calibration")

    # -- samples --
    def update(
        self,
        mag_counts: Sequence[int],
        accel_counts: Sequence[int],
        gyro_counts: Sequence[int] | None = None,
    ) -> CompassOutput:
        """One sample (counts, see module docstring) -> CompassOutput."""
        _fill3(self._mag, mag_counts, "mag_counts")
        _fill3(self._accel, accel_counts, "accel_counts")
        gyro = None
        if gyro_counts is not None:
            _fill3(self._gyro, gyro_counts, "gyro_counts")
            gyro = self._gyro
        out = self._out
        _check(
            _lib.compass_update(
                self._state, self._mag, self._accel, gyro, self._timestamp, ctypes.byref(out)
            ),
            "update",
        )
        self._timestamp = (self._timestamp + 1) % _TIMESTAMP_MODULUS
        valid = bool(out.heading_valid)
        return CompassOutput(
            heading_deg=float(out.heading_deg) if valid else math.nan,
            roll_deg=float(out.roll_deg),
            pitch_deg=float(out.pitch_deg),
            heading_valid=valid,
            calibrated=bool(out.calibrated),
            saturated=bool(out.saturated),
            packet=bytes(out.packet) if out.packet_ready else None,
            heading_decideg=int(out.heading_decideg),
            field_ut=float(out.field_ut),
            fit_error_pct=float(out.fit_error_pct),
            counter=int(out.counter),
            status=SampleStatus(out.sample_status),
            fit_status=FitStatus(out.fit_status),
        )

    def background_update(self, mag_counts: Sequence[int], accel_counts: Sequence[int]) -> None:
        """While stopped: one background sample into the buffer and the runtime fit (no
        heading); it takes the next timestamp, as an update would."""
        _fill3(self._mag, mag_counts, "mag_counts")
        _fill3(self._accel, accel_counts, "accel_counts")
        _check(
            _lib.compass_background_update(self._state, self._mag, self._accel, self._timestamp),
            "background update",
        )
        self._timestamp = (self._timestamp + 1) % _TIMESTAMP_MODULUS

    def update_batch(
        self, mag_counts: Any, accel_counts: Any, gyro_counts: Any = None
    ) -> BatchOutput:
        """N samples at once ((N, 3) counts each; gyro optional) -> BatchOutput."""
        mag = _as_counts(mag_counts, "mag_counts", 3)
        accel = _as_counts(accel_counts, "accel_counts", 3)
        n = mag.shape[0]
        if accel.shape[0] != n:
            raise FirmwareError(f"accel_counts has {accel.shape[0]} rows, mag_counts {n}")
        gyro = None
        if gyro_counts is not None:
            gyro = _as_counts(gyro_counts, "gyro_counts", 3)
            if gyro.shape[0] != n:
                raise FirmwareError(f"gyro_counts has {gyro.shape[0]} rows, mag_counts {n}")
        out = np.zeros(n, dtype=_OUTPUT_DTYPE)
        status = _lib.compass_update_batch(
            self._state,
            _i16p(mag),
            _i16p(accel),
            None if gyro is None else _i16p(gyro),
            self._timestamp,
            n,
            out.ctypes.data_as(_OUTP),
        )
        _check(status, "update_batch")
        self._timestamp = (self._timestamp + n) % _TIMESTAMP_MODULUS
        valid = out["heading_valid"].astype(bool)
        ready = np.flatnonzero(out["packet_ready"])
        packet_bytes = out["packet"][ready]
        return BatchOutput(
            heading_deg=np.where(valid, out["heading_deg"].astype(np.float64), np.nan),
            roll_deg=out["roll_deg"].astype(np.float64),
            pitch_deg=out["pitch_deg"].astype(np.float64),
            heading_valid=valid,
            calibrated=out["calibrated"].astype(bool),
            fit_error_pct=out["fit_error_pct"].astype(np.float64),
            field_ut=out["field_ut"].astype(np.float64),
            packets=[row.tobytes() for row in packet_bytes],
            heading_decideg=out["heading_decideg"].copy(),
            saturated=out["saturated"].astype(bool),
            status=out["sample_status"].copy(),
            fit_status=out["fit_status"].copy(),
            counter=out["counter"].copy(),
            packet_sample_index=ready,
        )

    # -- inspection --
    def _diag(self) -> _Diagnostics:
        d = _Diagnostics()
        _check(_lib.compass_get_diagnostics(self._state, ctypes.byref(d)), "diagnostics")
        return d

    def diagnostics(self) -> CompassDiagnostics:
        d = self._diag()
        return CompassDiagnostics(
            calibration_state=CalibrationState(d.calibration_state),
            fit_status=FitStatus(d.fit_status),
            fit_error_pct=float(d.fit_error_pct),
            field_ut=float(d.field_ut),
            hard_iron_ut=(
                float(d.hard_iron_ut[0]),
                float(d.hard_iron_ut[1]),
                float(d.hard_iron_ut[2]),
            ),
            buffer_count=int(d.buffer_count),
            dip_deg=float(d.dip_deg),
            saturation_seen=bool(d.saturation_seen),
            samples_produced=int(d.samples_produced),
            last_field_ut=float(d.last_field_ut),
            fit_samples=int(d.fit_samples),
            fits_accepted=int(d.fits_accepted),
            fit_attempts=int(d.fit_attempts),
            running=bool(d.running),
            rate_hz=int(d.rate_hz),
            runtime_fit=bool(d.runtime_fit_on),
            directions_mask=int(d.directions_mask),
        )

    def debug_buffer(self) -> tuple[npt.NDArray[np.int16], npt.NDArray[np.int32]]:
        """Copy of the measurement buffer: field counts (3, 7, 7, 7) and timestamps (7, 7, 7)."""
        b = np.zeros((3, _CELLS, _CELLS, _CELLS), dtype=np.int16)
        ts = np.zeros((_CELLS, _CELLS, _CELLS), dtype=np.int32)
        _check(
            _lib.compass_debug_buffer(self._state, _i16p(b), ts.ctypes.data_as(_I32P)),
            "debug buffer",
        )
        return b, ts

    def debug_buffer_insert(
        self, ijk: Sequence[int], mag_counts: Sequence[int], timestamp: int
    ) -> None:
        """Test hook: put a sample straight into buffer cell ijk at timestamp (no fit runs)."""
        cell = (ctypes.c_uint8 * 3)()
        for i in range(3):
            cell[i] = _int_in(ijk[i], 0, 255, "cell index")
        b = (ctypes.c_int16 * 3)()
        _fill3(b, mag_counts, "mag_counts")
        stamp = _int_in(timestamp, 0, 0xFFFFFFFF, "timestamp")
        _check(_lib.compass_debug_buffer_insert(self._state, cell, b, stamp), "debug insert")

    @property
    def timestamp(self) -> int:
        """The buffer time (31-bit sample counter) the next sample will get."""
        return self._timestamp


def _check_rate(rate_hz: int) -> None:
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | np.integer):
        raise FirmwareError(f"rate must be an integer number of Hz, got {rate_hz!r}")
    if not RATE_MIN_HZ <= int(rate_hz) <= RATE_MAX_HZ:
        raise FirmwareError(f"rate {rate_hz} Hz outside {RATE_MIN_HZ}..{RATE_MAX_HZ} Hz")


def _check_interval(recal_interval_s: float) -> float:
    if not (math.isfinite(recal_interval_s) and recal_interval_s > 0):
        raise FirmwareError(f"recal_interval_s must be finite and > 0, got {recal_interval_s}")
    return float(recal_interval_s)


def _tilt_code(tilt: str) -> int:
    try:
        return _TILT_MODES[tilt]
    except (KeyError, TypeError):
        raise FirmwareError(
            f"tilt must be one of {', '.join(TILT_MODE_NAMES)}, got {tilt!r}"
        ) from None


def _fill3(dst: Any, values: Sequence[int], what: str) -> None:
    try:
        n = len(values)
    except TypeError:
        raise FirmwareError(f"{what}: expected 3 counts, got {values!r}") from None
    if n != 3:
        raise FirmwareError(f"{what}: expected 3 counts, got {n}")
    for i in range(3):
        v = values[i]
        if isinstance(v, int | np.integer) and not isinstance(v, bool):
            iv = int(v)
        else:
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise FirmwareError(f"{what}: {v!r} is not a number") from None
            if not math.isfinite(fv) or fv != round(fv):
                raise FirmwareError(f"{what}: counts must be finite whole numbers, got {v!r}")
            iv = int(fv)
        if not _INT16_MIN <= iv <= _INT16_MAX:
            raise FirmwareError(f"{what}: {iv} outside the int16 range")
        dst[i] = iv


# ---- pure helpers ----------------------------------------------------------------------------
def fxos8700_odr_code(rate_hz: int) -> int:
    """CTRL_REG1 ODR code (hybrid mode) the driver writes for rate_hz."""
    _check_rate(rate_hz)
    return int(_lib.compass_fxos8700_odr_code(rate_hz))


def fxas21002_odr_code(rate_hz: int) -> int:
    """FXAS21002C CTRL_REG1 ODR code the driver writes for rate_hz (gyro tilt on)."""
    _check_rate(rate_hz)
    return int(_lib.compass_fxas21002_odr_code(rate_hz))


def butterworth(rate_hz: float, cutoff_hz: float) -> Biquad:
    """The firmware's 2nd-order Butterworth low-pass coefficients (bilinear, prewarped)."""
    c = _Biquad()
    _check(_lib.compass_butterworth(rate_hz, cutoff_hz, ctypes.byref(c)), "butterworth")
    return Biquad(float(c.b0), float(c.b1), float(c.b2), float(c.a1), float(c.a2))


def cell_index(accel_counts: Sequence[int]) -> tuple[int, int, int] | None:
    """Buffer cell (i, j, k) of an accelerometer sample; None for a (near) zero vector."""
    a = (ctypes.c_int16 * 3)()
    _fill3(a, accel_counts, "accel_counts")
    ijk = (ctypes.c_uint8 * 3)()
    status = _lib.compass_cell_index(a, ijk)
    if status == _Status.ERR_RANGE:
        return None
    _check(status, "cell index")
    return int(ijk[0]), int(ijk[1]), int(ijk[2])


def fit_hard_iron(mag_counts: Any) -> FitResult:
    """The firmware's 4-parameter hard-iron fit (with its gates) of (N, 3) mag counts."""
    mag = _as_counts(mag_counts, "mag_counts", 3)
    if mag.shape[0] > _FIT_MAX_SAMPLES:
        raise FirmwareError(f"fit: at most {_FIT_MAX_SAMPLES} samples, got {mag.shape[0]}")
    res = _FitResult()
    _check(_lib.compass_fit_hard_iron(_i16p(mag), mag.shape[0], ctypes.byref(res)), "fit")
    return FitResult(
        status=FitStatus(res.status),
        hard_iron_ut=(
            float(res.hard_iron_ut[0]),
            float(res.hard_iron_ut[1]),
            float(res.hard_iron_ut[2]),
        ),
        field_ut=float(res.field_ut),
        fit_error_pct=float(res.fit_error_pct),
        spread=float(res.spread),
        n_samples=int(res.n_samples),
    )


# ---- packers (the C side of the protocol golden vectors) ------------------------------------
def _int_in(value: Any, low: int, high: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise FirmwareError(f"{what}: expected an integer, got {value!r}")
    if not low <= int(value) <= high:
        raise FirmwareError(f"{what}: {value} outside {low}..{high}")
    return int(value)


def pack_heading_packet(headings_decideg: Sequence[int], first_counter: int) -> bytes:
    """compass_data: 8 headings in 0.1 degree (0..3599, or 0xFFF invalid) + the u32 counter."""
    if len(headings_decideg) != _FIFO_LEN:
        raise FirmwareError(f"expected {_FIFO_LEN} headings, got {len(headings_decideg)}")
    words = (ctypes.c_uint16 * _FIFO_LEN)()
    for i, h in enumerate(headings_decideg):
        value = _int_in(h, 0, HEADING_INVALID, "heading")
        if _HEADING_MAX_DECIDEG < value < HEADING_INVALID:
            raise FirmwareError(f"heading {value}: must be 0..3599 or 0xFFF")
        words[i] = value
    counter = _int_in(first_counter, 0, 0xFFFFFFFF, "first_counter")
    out = (ctypes.c_uint8 * _PACKET_LEN)()
    _lib.compass_pack_heading_packet(words, counter, out)
    return bytes(out)


def _records(records: Sequence[Sequence[int]], fields: int, what: str) -> Any:
    n = len(records)
    if n == 0:
        raise FirmwareError(f"{what}: at least one record needed")
    flat = (ctypes.c_int16 * (n * fields))()
    for k, rec in enumerate(records):
        if len(rec) != fields:
            raise FirmwareError(f"{what}: record {k} has {len(rec)} values, expected {fields}")
        for j, v in enumerate(rec):
            flat[k * fields + j] = _int_in(v, _INT16_MIN, _INT16_MAX, f"{what} record {k}")
    return flat


def pack_raw_frame(first_counter_lo: int, records: Sequence[Sequence[int]]) -> bytes:
    """compass_raw: u16 counter low bits + n records of 9 int16 (mag, accel, gyro counts)."""
    counter = _int_in(first_counter_lo, 0, 0xFFFF, "first_counter_lo")
    flat = _records(records, _RAW_RECORD_FIELDS, "raw frame")
    size = RAW_HEADER_LENGTH + RAW_RECORD_LENGTH * len(records)
    out = (ctypes.c_uint8 * size)()
    written = _lib.compass_pack_raw_frame(counter, flat, len(records), out, size)
    if written != size:
        raise FirmwareError(f"compass_pack_raw_frame wrote {written} bytes, expected {size}")
    return bytes(out)


def pack_accel_frame(first_counter: int, records: Sequence[Sequence[int]]) -> bytes:
    """compass_accel: u32 counter + n records of 3 int16."""
    counter = _int_in(first_counter, 0, 0xFFFFFFFF, "first_counter")
    flat = _records(records, _ACCEL_RECORD_FIELDS, "accel frame")
    size = ACCEL_HEADER_LENGTH + ACCEL_RECORD_LENGTH * len(records)
    out = (ctypes.c_uint8 * size)()
    written = _lib.compass_pack_accel_frame(counter, flat, len(records), out, size)
    if written != size:
        raise FirmwareError(f"compass_pack_accel_frame wrote {written} bytes, expected {size}")
    return bytes(out)


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE computed by the firmware."""
    raw = bytes(data)
    buf = (ctypes.c_uint8 * max(1, len(raw))).from_buffer_copy(raw.ljust(1, b"\0"))
    return int(_lib.compass_crc16(buf, len(raw)))
