#!/usr/bin/env bash
# Firmware C checks for the compass module (run from the repo root by scripts/test.sh):
#  (1) native gcc build of every firmware_sim/c/*.c with USE_COMPASS, warnings as errors (the
#      package build, setup.py, compiles the same firmware_sim/c/*.c);
#  (2) a build WITHOUT USE_COMPASS that compiles and contains no compass_ symbol;
#  (3) the C smoke program (tests/smoke.c) under AddressSanitizer + UBSan;
#  (4) the Cortex-M4F build (arm-none-eabi-gcc), its .text/.data/.bss sizes, and no software
#      double-precision helper (__aeabi_d*) or double libm call referenced;
#  (5) the Windows cross-compile (Debian's mingw-w64) into a DLL that exports the API;
#  (6) with valgrind: instructions of the 4-parameter solve and of a runtime fit attempt over a
#      full 250-cell buffer (tests/count_fit.c, callgrind, host gcc -O2).
#  (7) the fused compass_update's instructions per sample under valgrind callgrind (<= 2000).
set -euo pipefail
cd "$(dirname "$0")"

CC=${CC:-gcc}
ARM_CC=${ARM_CC:-arm-none-eabi-gcc}
WARN=(-Wall -Wextra -Werror -Wshadow -Wdouble-promotion -Wno-missing-field-initializers)
HOST_FLAGS=(-std=c99 -O2 "${WARN[@]}")
ARM_FLAGS=(-std=c99 -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os "${WARN[@]}")
SOURCES=(*.c)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

echo "-- (1) host build with USE_COMPASS: ${SOURCES[*]}"
for src in "${SOURCES[@]}"; do
    "$CC" "${HOST_FLAGS[@]}" -DUSE_COMPASS -c "$src" -o "$tmp/${src%.c}.o"
done

for header in *.h; do # every header compiles on its own (includes what it uses)
    printf '#include "%s"\n' "$header" | "$CC" "${HOST_FLAGS[@]}" -DUSE_COMPASS -I. -x c -fsyntax-only -
done
if grep -Eq '#include "compass_(test|math).h"' compass.h; then
    echo "FAIL: compass.h includes the test hooks or the internal maths header" >&2
    exit 1
fi
echo "   every header compiles on its own; compass.h leaves out compass_test.h, compass_math.h"

echo "-- (2) host build without USE_COMPASS"
for src in "${SOURCES[@]}"; do
    "$CC" "${HOST_FLAGS[@]}" -c "$src" -o "$tmp/off_${src%.c}.o"
done
off_symbols=$(for obj in "$tmp"/off_*.o; do nm -P "$obj" | awk '{ print $1 }'; done)
if grep -q 'compass_' <<<"$off_symbols"; then
    echo "FAIL: compass_ symbols in a build without USE_COMPASS:" >&2
    grep 'compass_' <<<"$off_symbols" >&2
    exit 1
fi
off_text=$(size -A "$tmp"/off_*.o | awk '$1 == ".text" { s += $2 } END { print s + 0 }')
if [ "$off_text" -ne 0 ]; then
    echo "FAIL: $off_text bytes of .text in a build without USE_COMPASS" >&2
    exit 1
fi
echo "   no compass_ symbols, .text 0 bytes"

echo "-- (3) smoke test under AddressSanitizer + UBSan"
"$CC" -std=c99 -O1 -g "${WARN[@]}" -DUSE_COMPASS -I. \
    -fsanitize=address,undefined,float-cast-overflow,float-divide-by-zero \
    -fno-sanitize-recover=all -fno-omit-frame-pointer \
    tests/smoke.c "${SOURCES[@]}" -lm -o "$tmp/smoke"
ASAN_OPTIONS=detect_leaks=1:abort_on_error=0 UBSAN_OPTIONS=print_stacktrace=1 "$tmp/smoke"

echo "-- (4) Cortex-M4F build ($ARM_CC)"
if ! command -v "$ARM_CC" >/dev/null; then
    echo "FAIL: $ARM_CC not found (Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi)" >&2
    exit 1
fi
arm_objs=()
for src in "${SOURCES[@]}"; do
    "$ARM_CC" "${ARM_FLAGS[@]}" -DUSE_COMPASS -c "$src" -o "$tmp/arm_${src%.c}.o"
    arm_objs+=("$tmp/arm_${src%.c}.o")
done
(cd "$tmp" && arm-none-eabi-size -t "${arm_objs[@]##*/}")
test_text=$(arm-none-eabi-size -A "$tmp/arm_compass_test.o" | awk '$1 == ".text" { print $2 }')
echo "   of which compass_test.o (ABI probes, test hooks; unused on a device): $test_text bytes"
printf '#include "compass.h"\ncompass_state_t compass_size_probe;\n' >"$tmp/state.c"
"$ARM_CC" "${ARM_FLAGS[@]}" -DUSE_COMPASS -I. -c "$tmp/state.c" -o "$tmp/state.o"
state_bytes=$(arm-none-eabi-size -A "$tmp/state.o" | awk '$1 == ".bss" || $1 == "COMMON" { s += $2 } END { print s + 0 }')
echo "   caller-owned compass_state_t (RAM, one per compass): $state_bytes bytes"
link_flags=("${ARM_FLAGS[@]}" -DUSE_COMPASS -I. -ffunction-sections -fdata-sections --specs=nosys.specs
    -Wl,--gc-sections)
if "$ARM_CC" "${link_flags[@]}" tests/link_image.c "${SOURCES[@]}" -lm -o "$tmp/image.elf" 2>/dev/null; then
    echo "   a linked image calling the whole API (tests/link_image.c, --gc-sections, newlib libm):"
    echo "   $(arm-none-eabi-size "$tmp/image.elf" | awk 'NR == 2 { print "text " $1 ", data " $2 ", bss " $3 " bytes" }')"
else
    echo "   (no linked-image size: linking needs libnewlib-arm-none-eabi)"
fi
defined=$(for obj in "${arm_objs[@]}"; do arm-none-eabi-nm --defined-only "$obj"; done | awk '{ print $NF }' | sort -u)
undefined=$(for obj in "${arm_objs[@]}"; do arm-none-eabi-nm -u "$obj"; done | awk '{ print $NF }' | sort -u |
    comm -23 - <(echo "$defined"))
echo "   external symbols the module needs: $(echo "$undefined" | tr '\n' ' ')"
if grep -q '^__aeabi_d' <<<"$undefined"; then
    echo "FAIL: the ARM objects use software double precision:" >&2
    grep '^__aeabi_d' <<<"$undefined" >&2
    exit 1
fi
if grep -Eq '^(sin|cos|tan|asin|acos|atan|atan2|sqrt|floor|fabs|pow|exp|log)$' <<<"$undefined"; then
    echo "FAIL: the ARM objects call double-precision libm functions" >&2
    exit 1
fi

echo "-- (5) Windows cross-compile (${MINGW_CC:=x86_64-w64-mingw32-gcc}): a DLL exporting the API"
if ! command -v "$MINGW_CC" >/dev/null; then
    echo "FAIL: $MINGW_CC not found (Debian: gcc-mingw-w64-x86-64)" >&2
    exit 1
fi
"$MINGW_CC" "${HOST_FLAGS[@]}" -DUSE_COMPASS -I. -shared -o "$tmp/compass.dll" "${SOURCES[@]}"
exported=$(x86_64-w64-mingw32-objdump -p "$tmp/compass.dll" | grep -c ' compass_' || true)
echo "   compass.dll exports $exported compass_ functions"
if [ "$exported" -lt 10 ]; then
    echo "FAIL: the Windows DLL exports too few compass_ functions" >&2
    exit 1
fi
echo "-- (6) cost of a fit over a full 250-cell buffer (valgrind callgrind, host gcc -O2)"
if command -v valgrind >/dev/null && command -v callgrind_annotate >/dev/null; then
    "$CC" -std=c99 -O2 -g "${WARN[@]}" -DUSE_COMPASS -I. tests/count_fit.c "${SOURCES[@]}" -lm \
        -o "$tmp/count_fit"
    "$tmp/count_fit" >/dev/null
    valgrind --tool=callgrind --callgrind-out-file="$tmp/fit.out" "$tmp/count_fit" >/dev/null 2>&1
    callgrind_annotate --inclusive=yes "$tmp/fit.out" 2>/dev/null | awk '
        /=> .*compass_fit_hard_iron \(/ { gsub(",", "", $1); solve = $1 }
        /=> .*compass_runtime_fit_attempt \(/ { gsub(",", "", $1); attempt = $1 }
        /=> .*compass_buffer_gather \(/ { gsub(",", "", $1); gather = $1 }
        END {
            printf "   4-parameter solve of 250 samples (compass_fit_hard_iron): %.0f instructions\n", solve / 100
            printf "   runtime fit attempt over 250 cells, re-scoring the fit in use: %.0f (of them gathering the cells %.0f)\n", attempt / 100, gather / 100
        }'
else
    echo "   (valgrind not installed: no instruction counts)"
fi
echo "-- (7) cost of the fused orientation: instructions per compass_update (valgrind callgrind,"
echo "   host gcc -O2, 60 s of wrist-walk at 200 Hz, runtime fit and its refits included)"
py=../../.venv/bin/python
if command -v valgrind >/dev/null && command -v callgrind_annotate >/dev/null && [ -x "$py" ]; then
    (cd ../.. && .venv/bin/python - "$tmp/wrist.i16" <<'PY'
import sys
import numpy as np
from firmware_sim.world.physics import simulate
c = simulate("wrist-walk", rate_hz=200.0, duration_s=60.0, seed=0, noise_ut=0.35).counts()
np.concatenate([c.mag, c.accel, c.gyro], axis=1).astype("<i2").tofile(sys.argv[1])
PY
    )
    "$CC" -std=c99 -O2 -g -DUSE_COMPASS -I. tests/count_update.c "${SOURCES[@]}" -lm -o "$tmp/count"
    valgrind --tool=callgrind --callgrind-out-file="$tmp/fused.out" "$tmp/count" "$tmp/wrist.i16" \
        fit_on fused 200 >/dev/null 2>&1
    fused_ir=$(callgrind_annotate --inclusive=yes "$tmp/fused.out" 2>/dev/null |
        awk '/compass_update \[/ && !u { gsub(",", "", $1); u = $1 } END { printf "%.0f", u / 12000 }')
    fit_ir=$(callgrind_annotate --inclusive=yes "$tmp/fused.out" 2>/dev/null |
        awk '/compass_runtime_fit_attempt \[/ && !u { gsub(",", "", $1); u = $1 } END { printf "%.0f", u / 12000 }')
    echo "   fused compass_update: $fused_ir instructions per sample on average ($fit_ir of them the"
    echo "   runtime fit's attempts); limit 2000"
    valgrind --tool=callgrind --callgrind-out-file="$tmp/inertial.out" "$tmp/count" "$tmp/wrist.i16" \
        fit_on fused 200 inertial >/dev/null 2>&1
    inertial_ir=$(callgrind_annotate --inclusive=yes "$tmp/inertial.out" 2>/dev/null |
        awk '/compass_update \[/ && !u { gsub(",", "", $1); u = $1 } END { printf "%.0f", u / 12000 }')
    echo "   with a stored accelerometer and gyroscope calibration applied: $inertial_ir per sample"
    if [ "$fused_ir" -gt 2000 ] || [ "$inertial_ir" -gt 2000 ]; then
        echo "FAIL: the fused compass_update costs more than 2000 instructions per sample" >&2
        exit 1
    fi
else
    echo "   (not measured: needs valgrind and the .venv of scripts/bootstrap.sh)"
fi
echo "-- firmware C checks passed"
