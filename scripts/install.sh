#!/usr/bin/env bash
# Install roboart into a virtual environment with the tested versions (requirements/lock.txt).
#
#   bash scripts/install.sh [EXTRAS]        EXTRAS default "sim"; "dev" is everything the tests need
#
# Environment: ROBOART_VENV  the venv (default .venv; made with `python3 -m venv` if missing)
#              ROBOART_LOCK  constraints file (default requirements/lock.txt; "none": newest in range)
#              ROBOART_FRESH=1  delete the venv first
# Used by the README's command 1, by scripts/test.sh (README command 2 and CI) and scripts/refresh_lock.sh.
set -euo pipefail
cd "$(dirname "$0")/.."

EXTRAS=${1:-sim}
VENV=${ROBOART_VENV:-.venv}
LOCK=${ROBOART_LOCK:-requirements/lock.txt}

if [ "${ROBOART_FRESH:-0}" = 1 ]; then rm -rf "$VENV"; fi
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "roboart needs Python >= 3.11 (found $("$PY" -V)); make the venv with a newer python3" >&2; exit 2; }

# torch first and pinned: an unpinned torch pulls a multi-GB CUDA build.
"$PY" -m pip install -q "torch==2.13.0"
if [ "$LOCK" = none ]; then
  "$PY" -m pip install -q -e ".[$EXTRAS]"
else
  "$PY" -m pip install -q -c "$LOCK" -e ".[$EXTRAS]"
fi
