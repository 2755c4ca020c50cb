"""Fuzzing: every decoder fed random bytes of every length 0..64 raises only ProtocolError.

The default run uses a few thousand strings; `--slow` runs 100,000 strings
(each string goes to every decoder) and prints the count and the time.
"""

from __future__ import annotations

import json
import random
import time
from collections import Counter
from collections.abc import Callable
from importlib import resources

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import (
    AccelFrame,
    AccelMode,
    Calibration,
    Command,
    Ctrl,
    HeadingPacket,
    Interval,
    ProtocolError,
    RawFrame,
    Status,
    crc16_ccitt_false,
    parse_advertising_data,
)

DECODERS: dict[str, Callable[[bytes], object]] = {
    "heading_packet": HeadingPacket.from_bytes,
    "ctrl": Ctrl.from_bytes,
    "interval": Interval.from_bytes,
    "raw_frame": RawFrame.from_bytes,
    "accel_mps2": lambda b: AccelFrame.from_bytes(b, AccelMode.MPS2),
    "accel_degrees": lambda b: AccelFrame.from_bytes(b, AccelMode.DEGREES),
    "calibration": Calibration.from_bytes,
    "status": Status.from_bytes,
    "command": Command.decode,
    "advertising": parse_advertising_data,
}

VECTORS = json.loads(resources.files("protocol").joinpath("vectors.json").read_text("ascii"))
SEEDS = [
    bytes.fromhex(c["hex"])
    for key in ("heading_packet", "raw_frame", "accel_frame", "calibration", "status")
    for c in VECTORS[key]
]


def feed(data: bytes, tally: Counter[str]) -> None:
    """Decode with every decoder; anything but ProtocolError fails the test."""
    for name, decode in DECODERS.items():
        try:
            decoded = decode(data)
        except ProtocolError as exc:
            assert str(exc), name
            tally[f"{name}:error"] += 1
            tally[f"{name}:{exc.kind.value}"] += 1
        else:
            tally[f"{name}:ok"] += 1
            if name not in ("advertising", "command"):  # re-encoding a decoded value is exact
                assert bytes(decoded) == data, name  # type: ignore[call-overload]


def total(tally: Counter[str]) -> int:
    return sum(v for k, v in tally.items() if k.endswith((":ok", ":error")))


def random_strings(rng: random.Random, n: int) -> list[bytes]:
    out = []
    for i in range(n):
        if i % 4 == 3:  # mutate a valid value: reaches the checks behind the length check
            data = bytearray(rng.choice(SEEDS))
            for _ in range(rng.randint(1, 3)):
                data[rng.randrange(len(data))] = rng.randrange(256)
            if len(data) == 48 and rng.random() < 0.5:  # re-seal the calibration's CRC
                data[46:48] = crc16_ccitt_false(bytes(data[:46])).to_bytes(2, "little")
            out.append(bytes(data))
        else:
            out.append(rng.randbytes(rng.randint(0, 64)))
    return out


def run_fuzz(n: int, seed: int) -> tuple[Counter[str], float]:
    rng = random.Random(seed)
    tally: Counter[str] = Counter()
    strings = random_strings(rng, n)
    t0 = time.perf_counter()
    for data in strings:
        feed(data, tally)
    return tally, time.perf_counter() - t0


def test_every_length_0_to_64() -> None:
    rng = random.Random(1)
    tally: Counter[str] = Counter()
    for length in range(65):
        for _ in range(30):
            feed(rng.randbytes(length), tally)
    assert total(tally) == 65 * 30 * len(DECODERS)
    # the fixed-length decoders accepted some random values and refused others
    for name in ("heading_packet", "ctrl", "interval", "raw_frame", "accel_mps2"):
        assert tally[f"{name}:ok"] > 0 and tally[f"{name}:error"] > 0, name


def test_fuzz_default_budget() -> None:
    tally, elapsed_s = run_fuzz(4000, seed=2)
    print(f"\nfuzz: 4000 strings x {len(DECODERS)} decoders in {elapsed_s:.2f} s")
    # mutated, re-sealed calibrations reach every check behind the CRC
    for kind in ("ok", "crc", "implausible"):
        assert tally[f"calibration:{kind}"] > 0, (kind, tally)


@settings(max_examples=500)
@given(st.binary(min_size=0, max_size=64))
def test_fuzz_hypothesis(data: bytes) -> None:
    feed(data, Counter())


@pytest.mark.slow
def test_fuzz_100000() -> None:
    n = 100_000
    tally, elapsed_s = run_fuzz(n, seed=3)
    decodes = total(tally)
    print(
        f"\nfuzz: {n} random strings x {len(DECODERS)} decoders = {decodes} decodes in "
        f"{elapsed_s:.1f} s; accepted: "
        + ", ".join(f"{k.split(':')[0]} {v}" for k, v in sorted(tally.items()) if k.endswith(":ok"))
    )
    assert decodes == n * len(DECODERS)


@pytest.mark.parametrize("name", list(DECODERS))
def test_bytes_like_and_wrong_types(name: str) -> None:
    """bleak hands over bytearray; memoryview works too; anything else is a ProtocolError."""
    decode = DECODERS[name]
    for seed in [*SEEDS, b"\x01", b"\x32"]:
        for form in (bytearray(seed), memoryview(seed)):
            try:
                a = decode(seed)
            except ProtocolError as exc:
                with pytest.raises(ProtocolError) as again:
                    decode(form)  # type: ignore[arg-type]
                assert again.value.kind is exc.kind
            else:
                assert decode(form) == a  # type: ignore[arg-type]
    for wrong in (None, "0100", 1, [1, 2, 3], 1.5):
        with pytest.raises(ProtocolError):
            decode(wrong)  # type: ignore[arg-type]
