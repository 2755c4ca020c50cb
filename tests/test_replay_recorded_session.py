"""A recorded session replayed against its stored output: the regression for the whole replay
path (CSV reading, the firmware C module's filter, tilt, runtime fit and heading, CSV writing).

tests/data/figure-eight-50hz-raw.csv is 8 s of a figure-eight at 50 Hz streamed from the
emulated unit by `compass-studio stream --mode raw`; figure-eight-50hz-replay.csv is what
`compass-studio replay` made of it (tests/data/README.md says how to make both again). The
replay runs in tests/data with the same relative input name, so even the header is the same.

Comparison: every header line, the column names, the row count and every text cell must be
equal. A numeric cell that differs as text may differ by at most 0.002 (two units in the last
printed digit; headings modulo 360): the output is a pure function of the input, and on the
platform that made it the files are equal byte for byte (the test prints how many cells were
not), but the C library's float functions (atan2f, sinf, cosf) need not be
correctly rounded and differ between C libraries and their versions, which can round the third
decimal the other way. A change of algorithm moves headings by far more than that, and moves
the row where `calibrated` (compared exactly) turns 1.
"""

from __future__ import annotations

import csv
import math
import subprocess
from pathlib import Path

from tests.support.cli import console_script

DATA = Path(__file__).parent / "data"
RECORDING = "figure-eight-50hz-raw.csv"
EXPECTED = DATA / "figure-eight-50hz-replay.csv"
TOLERANCE = 0.002
EXACT_COLUMNS = {"t_s", "calibrated"}


def _split(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    lines = path.read_text().splitlines()
    header = [line for line in lines if line.startswith("#")]
    rows = list(csv.DictReader(line for line in lines if not line.startswith("#")))
    return header, rows


def _close(column: str, got: str, want: str) -> bool:
    if column in EXACT_COLUMNS or not got or not want:
        return False
    diff = abs(float(got) - float(want))
    if column == "heading_deg":
        diff = min(diff, 360.0 - diff)
    return math.isfinite(diff) and diff <= TOLERANCE


def test_replay_of_the_stored_session_matches_its_stored_output(tmp_path: Path) -> None:
    out = tmp_path / "replay.csv"
    proc = subprocess.run(
        [console_script(), "replay", RECORDING, "--out", str(out)],
        cwd=DATA,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    got_header, got = _split(out)
    want_header, want = _split(EXPECTED)
    assert got_header == want_header
    assert len(got) == len(want) == 400
    assert list(got[0]) == list(want[0])
    assert sum(r["calibrated"] == "1" for r in want) > 100  # the runtime fit was accepted
    differing = []
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        for column, value in w.items():
            if g[column] != value:
                differing.append((i, column, g[column], value))
    print(f"\n{len(got)} rows, {len(differing)} cells differ as text (within {TOLERANCE})")
    too_far = [d for d in differing if not _close(d[1], d[2], d[3])]
    assert not too_far, f"{len(too_far)} cells differ (row, column, got, expected): {too_far[:5]}"
