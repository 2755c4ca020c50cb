#!/usr/bin/env bash
# Set up and open Compass Studio on the emulated Oloni unit (no Bluetooth adapter needed).
# Extra arguments go to compass-studio.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
if [ -z "${DISPLAY:-}${WAYLAND_DISPLAY:-}${QT_QPA_PLATFORM:-}" ]; then
    echo "no display here: the studio's window is drawn offscreen (QT_QPA_PLATFORM=offscreen)" >&2
    export QT_QPA_PLATFORM=offscreen
fi
exec .venv/bin/compass-studio --sim "$@"
