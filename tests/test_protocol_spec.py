"""PROTOCOL.md and the code agree: the characteristic table, and every worked example's hex."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from importlib import resources
from pathlib import Path

import pytest

from protocol import CHARACTERISTICS, SERVICE_UUID, Characteristic

SPEC = resources.files("protocol").joinpath("PROTOCOL.md").read_text(encoding="utf-8")
VECTORS = json.loads(resources.files("protocol").joinpath("vectors.json").read_text("ascii"))

PROPERTY_WORDS = {
    "read": "read",
    "write": "write",
    "write without response": "write-without-response",
    "notify": "notify",
}


def table_rows() -> dict[str, tuple[str, str, str]]:
    rows = {}
    for line in SPEC.splitlines():
        m = re.match(r"\| (service )?`(\w+)` \| ([0-9a-f-]{36}) \| ([^|]*) \|([^|]*)\|", line)
        if m:
            rows[m.group(2)] = (m.group(3), m.group(4).strip(), m.group(5).strip())
    return rows


def test_characteristic_table_matches_code() -> None:
    rows = table_rows()
    assert rows.pop("compass")[0] == SERVICE_UUID
    assert list(rows) == [c.name for c in CHARACTERISTICS]
    for c in CHARACTERISTICS:
        uuid, props, length = rows[c.name]
        assert uuid == c.uuid, c.name
        assert tuple(PROPERTY_WORDS[p.strip()] for p in props.split(",")) == c.property_names
        assert length == (str(c.length) if c.length is not None else variable_length(c))


def variable_length(c: Characteristic) -> str:
    return f"{c.min_length - c.record_length} + {c.record_length} n"


def test_worked_examples_are_golden_vectors() -> None:
    examples = SPEC[SPEC.index("## 17. Worked examples") :]
    known = {
        c["hex"]
        for key, cases in VECTORS.items()
        if isinstance(cases, list)
        for c in cases
        if isinstance(c, dict) and "hex" in c
    }
    found = 0
    for block in re.findall(r"`([0-9a-f ]{20,}\s*[0-9a-f ]*)`", examples.replace("\n  ", " ")):
        hexstr = block.replace(" ", "")
        assert hexstr in known, block
        found += 1
    assert found == 8  # data x3, raw, accel, calibration, inertial calibration, status


def test_reference_c_code_in_the_spec(tmp_path: Path) -> None:
    """Section 18's C code compiles (C99, warnings as errors) and reproduces the vectors."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc not installed")
    code = SPEC[SPEC.index("## 18. Reference code in C") :].split("```c\n")[1].split("```")[0]
    lines = [
        "#include <math.h>",
        "#include <stdint.h>",
        "#include <stddef.h>",
        "#include <stdio.h>",
        code,
        "int main(void) {",
        '    printf("%04x\\n", crc16_ccitt_false((const uint8_t *)"123456789", 9));',
        "    uint8_t out[16];",
    ]
    for case in VECTORS["heading_packet"]:
        values = ", ".join(str(v) for v in case["headings_decideg"])
        lines += [
            "    {",
            f"        const uint16_t d[8] = {{{values}}};",
            f"        pack_heading_packet(d, {case['first_counter']}u, out);",
            '        for (int i = 0; i < 16; i++) printf("%02x", out[i]);',
            '        printf(" %08x\\n", heading_packet_counter(out));',
            "    }",
        ]
    angles = [359.96, 359.94, -0.5, 720.1, 0.04, 90.0]
    lines += [f'    printf("%u\\n", heading_to_decideg({a}f));' for a in angles]
    lines += ["    return 0;", "}"]
    src = tmp_path / "ref.c"
    src.write_text("\n".join(lines))
    exe = tmp_path / "ref"
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wdouble-promotion"]
    subprocess.run([gcc, *flags, str(src), "-o", str(exe), "-lm"], check=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    assert out[0] == "29b1"
    for k, case in enumerate(VECTORS["heading_packet"]):
        assert out[1 + 2 * k] == case["hex"]
        assert int(out[2 + 2 * k], 16) == case["first_counter"]
    assert [int(v) for v in out[-len(angles) :]] == [0, 3599, 3595, 1, 0, 900]
