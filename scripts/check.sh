#!/usr/bin/env bash
# The fast inner loop, in a checkout where scripts/test.sh (or scripts/bootstrap.sh) ran once:
# lint (ruff check, format check), types (mypy) and the fast tests, in under a minute. No
# set-up, no firmware C checks, no PostgreSQL, no GUI and no subprocess streams: those are in
# the whole suite, `bash scripts/test.sh`. Extra arguments go to pytest (e.g. -x, -k fit).
# The fast tests are the protocol, the firmware module, the calibration engine, the recording
# formats and replay, the session's ring buffers, the emulator's models and the Qt-free GUI
# helpers, chosen by file name below, so a new test file with one of these prefixes is in.
set -euo pipefail
cd "$(dirname "$0")/.."
start_ns=$(date +%s%N)
report_time() {
    local rc=$? elapsed_ms=$((($(date +%s%N) - start_ns) / 1000000))
    local verdict="passed"
    [ "$rc" -eq 0 ] || verdict="FAILED (exit status $rc)"
    printf '== check.sh %s: lint, types and the fast tests in %d.%01d s\n' "$verdict" \
        $((elapsed_ms / 1000)) $((elapsed_ms % 1000 / 100))
}
trap report_time EXIT
if [ ! -x .venv/bin/python ]; then
    echo "no .venv here: run 'bash scripts/test.sh' (or scripts/bootstrap.sh) once first" >&2
    exit 2
fi
export PATH="$PWD/.venv/bin:$PATH"
# the C module is compiled by the editable install: rebuild it when a C file is newer
so=$(ls firmware_sim/_compass_native*.so 2>/dev/null | head -n 1 || true)
if [ -z "$so" ] || [ -n "$(find firmware_sim/c setup.py -newer "$so" \( -name '*.[ch]' -o -name setup.py \) 2>/dev/null)" ]; then
    echo "== the C module changed: rebuilding it (pip install -e . --no-deps)"
    python -m pip install -q -e . --no-deps
fi

echo "== ruff"
ruff check .
ruff format --check .
echo "== mypy"
mypy
echo "== fast tests"
shopt -s nullglob
python -m pytest -q \
    tests/test_protocol_*.py tests/test_firmware_*.py tests/test_calibration_*.py \
    tests/test_recording_*.py tests/test_replay_*.py tests/test_session_ringbuffer.py \
    tests/test_sim_*.py tests/gui/test_gui_pure.py "$@"
