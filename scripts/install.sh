#!/usr/bin/env bash
# Install roboart into a virtual environment with the tested versions (requirements/lock.txt).
#
#   bash scripts/install.sh [EXTRAS]        EXTRAS default "sim"; "dev" is everything the tests need
#
# Environment: ROBOART_VENV  the venv (default .venv; made with `python3 -m venv` if missing)
#              ROBOART_LOCK  the lock (default requirements/lock.txt, pins with sha256 hashes; "none": newest in range)
#              ROBOART_FRESH=1  delete the venv first
#              ROBOART_EDITABLE_MODE  setuptools' editable mode (default strict: a link tree of the files
#                 under build/__editable__.*/roboart/, which mypy, pyright, jedi and import-linter follow
#                 like an installed package; "lenient" uses an import hook no static tool runs). In strict
#                 mode a NEW or renamed module needs this script again; edits to existing files need nothing.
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
MODE=(--config-settings "editable_mode=${ROBOART_EDITABLE_MODE:-strict}")
if [ "$LOCK" = none ]; then
  "$PY" -m pip install -q "${MODE[@]}" -e ".[$EXTRAS]"
  exit 0
fi

# The lock's hashes (scripts/hash_lock.py) are those of the files pip picks on the platform the set
# was tested on. There, "dev" (the whole tested set: CI and the README's test command) installs in
# pip's hash-checking mode: every file must match its sha256 in the lock, then the project itself
# goes in without dependencies (an editable install has no hash, and everything it needs is in).
same_platform() {
  "$PY" -c 'import platform, sys; sys.exit(not (sys.platform == "linux" and platform.machine() == "x86_64"
            and sys.version_info[:2] == (3, 11)))'
}
if [ "$EXTRAS" = dev ] && grep -q -- '--hash=sha256:' "$LOCK" && same_platform; then
  "$PY" -m pip install -q --require-hashes --no-deps -r "$LOCK"
  "$PY" -m pip install -q --no-deps --no-build-isolation "${MODE[@]}" -e ".[$EXTRAS]"
  "$PY" -m pip check
else
  # a constraints file carries no hashes (pip would then require them of the project itself)
  PINS=$(mktemp)
  trap 'rm -f "$PINS"' EXIT
  sed -E -e '/^[[:space:]]*--hash=/d' -e 's/[[:space:]]*\\$//' "$LOCK" > "$PINS"
  "$PY" -m pip install -q -c "$PINS" "${MODE[@]}" -e ".[$EXTRAS]"
fi
