#!/usr/bin/env bash
# Install smoke run: per Python version, build the sdist and from it the wheel (`python -m
# build`), check what the wheel carries, install it into a fresh virtual environment OUTSIDE
# the checkout and run the installed tools from another directory against the emulated unit:
#   compass-studio scan --sim --json; stream --sim --mode raw (a recording); calibrate --sim;
#   replay of that recording; `python -m firmware_sim serve` starting (its listening line,
#   then a scan over its HCI socket, then stopped), once more from inside an unpacked source
#   tree that shadows the installed package; the studio under QT_QPA_PLATFORM=offscreen for a
#   few seconds (`compass-studio --sim --soak S` where the CLI has it, else the screenshot job).
#
# Usage: bash scripts/smoke_install.sh [PYTHON ...]
#   default: python3.11 python3.12 python3.13, each from PATH or else from pyenv
#   (`pyenv root`/versions/3.X*/bin/python3.X); a version found nowhere is skipped with a line
#   saying so. Needs the network or a pip cache (the dependencies are installed per version).
#   SMOKE_DIR=DIR works there (default: a new temporary folder); SMOKE_KEEP=1 keeps it.
# Prints one line per step and a summary table (pass/fail, wheel size, build and install
# time); exits 1 if any version failed, 0 otherwise (skipped versions are listed, not failed).
# Takes minutes per version (the dependencies' download on a cold cache dominates): it is not
# part of the default test run.
set -uo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd -P)

case "$(uname -s)" in
    Darwin) LIB=_compass_native.dylib ;;
    MINGW* | MSYS* | CYGWIN*) LIB=_compass_native.dll ;;
    *) LIB=_compass_native.so ;;
esac

WORK=${SMOKE_DIR:-$(mktemp -d "${TMPDIR:-/tmp}/compass-smoke.XXXXXX")}
mkdir -p "$WORK"
WORK=$(cd "$WORK" && pwd -P)
case "$WORK/" in
    "$REPO"/*)
        echo "smoke: SMOKE_DIR must be outside the checkout ($REPO)" >&2
        exit 2
        ;;
esac
[ "${SMOKE_KEEP:-0}" = 1 ] || trap 'rm -rf "$WORK"' EXIT

now() { python3 -c 'import time; print(f"{time.time():.3f}")' 2>/dev/null || date +%s; }
elapsed() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

find_python() { # $1 = 3.X -> path of a working interpreter of that version, or nothing
    local exe="python$1" root candidate
    local candidates=()
    command -v "$exe" >/dev/null 2>&1 && candidates+=("$(command -v "$exe")")
    if command -v pyenv >/dev/null 2>&1 && root=$(pyenv root 2>/dev/null); then
        candidates+=("$root"/versions/"$1"*/bin/"$exe")
    fi
    for candidate in "${candidates[@]}"; do # a pyenv shim on PATH may not run: try it
        if [ -x "$candidate" ] && [ "$("$candidate" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" = "$1" ]; then
            echo "$candidate"
            return
        fi
    done
}

limited() { # $1 = seconds, then a command: `timeout` where there is one (not on stock macOS)
    local seconds=$1
    shift
    if command -v timeout >/dev/null 2>&1; then timeout "$seconds" "$@"; else "$@"; fi
}

native_path() { # a path as the interpreter spells it (Windows: C:/...; elsewhere unchanged)
    if command -v cygpath >/dev/null 2>&1; then cygpath -m "$1"; else echo "$1"; fi
}

venv_bin() { # a venv's scripts folder (bin, or Scripts on Windows)
    if [ -d "$1/Scripts" ]; then echo "$1/Scripts"; else echo "$1/bin"; fi
}

SUMMARY=()
FAILED=0

smoke_one() { # $1 = interpreter; sets STEP on failure
    local py=$1 tag dir t0 t1 wheel sdist bin port
    tag=$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])') || return 1
    dir="$WORK/py$tag"
    rm -rf "$dir"
    mkdir -p "$dir/run"
    local log="$dir/log.txt"
    echo "== Python $tag ($py), work folder $dir"

    STEP="build (python -m build: sdist, then the wheel from it)"
    "$py" -m venv "$dir/build-env" >>"$log" 2>&1 || return 1
    "$(venv_bin "$dir/build-env")/python" -m pip install -q build >>"$log" 2>&1 || return 1
    t0=$(now)
    "$(venv_bin "$dir/build-env")/python" -m build --outdir "$dir/dist" "$REPO" >>"$log" 2>&1 ||
        return 1
    t1=$(now)
    BUILD_S=$(elapsed "$t0" "$t1")
    wheel=$(ls "$dir"/dist/*.whl)
    sdist=$(ls "$dir"/dist/*.tar.gz)
    WHEEL_NAME=$(basename "$wheel")
    WHEEL_KB=$(($(wc -c <"$wheel") / 1024))
    echo "   built $WHEEL_NAME ($WHEEL_KB KiB) and $(basename "$sdist") in $BUILD_S s"

    STEP="wheel contents"
    "$(venv_bin "$dir/build-env")/python" - "$wheel" "$LIB" <<'EOF' || return 1
import sys, zipfile
wheel, lib = sys.argv[1], sys.argv[2]
names = set(zipfile.ZipFile(wheel).namelist())
need = [f"firmware_sim/{lib}", "protocol/PROTOCOL.md", "protocol/vectors.json",
        "firmware_sim/c/compass.h", "compass_studio/cli.py", "compass_studio/gui/app.py"]
missing = [n for n in need if n not in names]
stray = sorted(n for n in names if n.startswith("tests/") or "_compass_native.cpython" in n)
if "-py3-none-" not in wheel:
    sys.exit(f"wheel tag is not py3-none-PLATFORM: {wheel}")
if missing or stray:
    sys.exit(f"wheel: missing {missing}, should not carry {stray}")
print(f"   wheel carries {len(names)} files, among them {', '.join(need[:4])}")
EOF

    STEP="install into a fresh venv"
    "$py" -m venv "$dir/venv" >>"$log" 2>&1 || return 1
    bin=$(venv_bin "$dir/venv")
    t0=$(now)
    "$bin/python" -m pip install -q "$wheel" >>"$log" 2>&1 || return 1
    t1=$(now)
    INSTALL_S=$(elapsed "$t0" "$t1")
    echo "   pip install of the wheel (with its dependencies) in $INSTALL_S s"

    cd "$dir/run" || return 1
    # Keep the user's data folders out of it (records, the emulated unit's memory).
    XDG_DATA_HOME=$(native_path "$dir/xdg")
    COMPASS_STUDIO_EMULATOR_DIR=$(native_path "$dir/nvm")
    export XDG_DATA_HOME COMPASS_STUDIO_EMULATOR_DIR QT_QPA_PLATFORM=offscreen
    local cs="$bin/compass-studio"

    STEP="compass-studio scan --sim --json"
    limited 120 "$cs" scan --sim --json --timeout 3 >scan.json 2>>"$log" || return 1
    "$bin/python" -c 'import json,sys; u=json.load(open("scan.json"))["units"]; assert u, u; print("   scan:", u[0]["name"])' ||
        return 1

    STEP="compass-studio stream --sim --mode raw"
    limited 120 "$cs" stream --sim --rate 50 --mode raw --duration 3 --out rec.csv --json \
        >stream.json 2>>"$log" || return 1
    "$bin/python" -c 'import json; s=json.load(open("stream.json")); assert s["received"] > 0, s; print("   stream: received", s["received"], "lost", s["lost"])' ||
        return 1

    STEP="compass-studio calibrate --sim"
    limited 180 "$cs" calibrate --sim --duration 15 --records "sqlite:///$(native_path "$dir/records.db")" \
        --out cal.json --json >cal.json.out 2>>"$log" || return 1
    "$bin/python" -c 'import json; c=json.load(open("cal.json.out")); assert c["verdict"] in ("good","acceptable","poor","refused"), c; print("   calibrate: verdict", c["verdict"], "fit error", c["fit_error_pct"], "%")' ||
        return 1

    STEP="compass-studio replay of the recording"
    limited 120 "$cs" replay rec.csv --out replayed.csv >>"$log" 2>&1 || return 1
    "$bin/python" -c 'rows=sum(1 for l in open("replayed.csv") if l[:1].isdigit()); assert rows > 0; print("   replay:", rows, "rows")' ||
        return 1

    STEP="python -m firmware_sim serve (from $dir/run)"
    serve_check "$bin" "$dir/run" || return 1

    STEP="python -m firmware_sim serve from an unpacked source tree (shadows the installed package)"
    tar -xzf "$sdist" -C "$dir" || return 1
    serve_check "$bin" "$(ls -d "$dir"/compass_studio-*/)" || return 1
    cd "$dir/run" || return 1

    if "$cs" --help 2>/dev/null | grep -q -- "--soak"; then
        STEP="compass-studio --sim --soak 5 (offscreen)"
        limited 180 "$cs" --sim --soak 5 --json >soak.json 2>>"$log" || return 1
        "$bin/python" -c 'import json; s=json.loads(open("soak.json").read().splitlines()[-1]); assert s["received"] > 0, s; print("   studio soak:", s["seconds"], "s, received", s["received"], "lost", s["lost"], "fps", s["fps"])' ||
            return 1
    else
        STEP="studio start (screenshot job, offscreen; this CLI has no --soak)"
        limited 180 "$bin/python" -m compass_studio.gui.screenshot shot.png --seconds 4 --no-gl \
            >shot.json 2>>"$log" || return 1
        "$bin/python" -c 'import json; s=json.loads(open("shot.json").read().splitlines()[-1]); assert s["received"] > 0, s; print("   studio:", s["platform"], "received", s["received"], "verdict", s["verdict"])' ||
            return 1
    fi
    return 0
}

serve_check() { # $1 = venv scripts folder, $2 = folder to start it from
    local bin=$1 from=$2 pid line port i
    (cd "$from" && exec "$bin/python" -m firmware_sim serve --hci tcp-server:127.0.0.1:0 \
        >"$WORK/serve.out" 2>"$WORK/serve.err") &
    pid=$!
    line=""
    for i in $(seq 1 600); do
        line=$(grep -m1 "^listening on" "$WORK/serve.out" 2>/dev/null) && break
        kill -0 "$pid" 2>/dev/null || break
        sleep 0.1
    done
    if [ -z "$line" ]; then
        kill "$pid" 2>/dev/null
        wait "$pid" 2>/dev/null
        echo "   serve printed no listening line; its stderr:" >&2
        tail -n 5 "$WORK/serve.err" >&2
        return 1
    fi
    port=${line##*:}
    limited 60 "$bin/compass-studio" scan --hci "tcp-client:127.0.0.1:$port" --json --timeout 3 \
        >"$WORK/serve-scan.json" 2>>"$WORK/serve.err"
    local scan_status=$?
    kill "$pid" 2>/dev/null
    wait "$pid" 2>/dev/null
    [ $scan_status -eq 0 ] && grep -q '"name"' "$WORK/serve-scan.json" || {
        echo "   a scan over $line found no unit" >&2
        return 1
    }
    echo "   serve from $from: '$line', a scan over it found a unit, stopped"
}

if [ $# -gt 0 ]; then
    PYTHONS=("$@")
else
    PYTHONS=()
    for v in 3.11 3.12 3.13; do
        p=$(find_python "$v")
        if [ -n "$p" ]; then
            PYTHONS+=("$p")
        else
            echo "SKIP Python $v: no python$v on PATH or in pyenv"
            SUMMARY+=("$(printf '| %-6s | %-7s | %-48s | %8s | %7s | %9s | %7s |' "$v" skipped - - - - -)")
        fi
    done
fi

for py in "${PYTHONS[@]}"; do
    STEP="" BUILD_S="-" INSTALL_S="-" WHEEL_NAME="-" WHEEL_KB="-"
    start=$(now)
    if smoke_one "$py"; then
        result=pass
    else
        result=FAIL
        FAILED=1
        echo "FAIL ($py): $STEP; log: ${WORK}/py*/log.txt (SMOKE_KEEP=1 keeps it)" >&2
    fi
    cd "$REPO" || exit 1
    version=$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || echo "$py")
    SUMMARY+=("$(printf '| %-6s | %-7s | %-48s | %8s | %7s | %9s | %7s |' "$version" "$result" \
        "$WHEEL_NAME" "$WHEEL_KB" "$BUILD_S" "$INSTALL_S" "$(elapsed "$start" "$(now)")")")
done

echo
printf '| %-6s | %-7s | %-48s | %8s | %7s | %9s | %7s |\n' python result wheel "size KiB" "build s" "install s" "total s"
printf '%s\n' "${SUMMARY[@]}"
exit $FAILED
