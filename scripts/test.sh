#!/usr/bin/env bash
# The whole test suite: lint, format check, type check, the firmware C checks (warnings as
# errors, AddressSanitizer/UBSan smoke run, Cortex-M4F build with sizes) and pytest.
# Extra arguments go to pytest (for example: scripts/test.sh -k protocol, or --slow).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export PATH="$PWD/.venv/bin:$PATH"

echo "== ruff"
ruff check .
ruff format --check .
echo "== mypy"
mypy
echo "== firmware C checks"; bash firmware_sim/c/check.sh
echo "== PostgreSQL for the records test"
# stopped and removed however the run ends (a failure, Ctrl-C, a kill)
trap 'declare -F pg_stop >/dev/null && pg_stop' EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
source scripts/postgres.sh
# two worker processes (COMPASS_TEST_WORKERS; 0: one process): the long tests wait on
# real-time streams, not on the CPU, so two of them overlap (16 min -> 9 min with a busy core)
echo "== pytest"; python -m pytest -n "${COMPASS_TEST_WORKERS:-2}" "$@"
