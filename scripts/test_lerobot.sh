#!/usr/bin/env bash
# The tests against LeRobot itself (pytest marker `lerobot`), in a second venv with Python 3.12:
# lerobot 0.7 needs Python >= 3.12, the main venv may be 3.11. Called by scripts/test.sh (README
# command 2, CI); runs alone too. Arguments go to pytest.
#
#   bash scripts/test_lerobot.sh [PYTEST ARGS]
#   bash scripts/test_lerobot.sh --refresh-lock    re-resolve in a fresh venv, test, rewrite the lock if they pass
#
# Environment: ROBOART_LEROBOT_VENV  the venv (default .venv-lerobot)
#              ROBOART_LEROBOT_LOCK  constraints (default requirements/lock-lerobot-py312.txt)
#              ROBOART_PYTHON312     the interpreter (default: python3.12 on PATH, else pyenv's)
#              ROBOART_FRESH=1       a new venv (as scripts/install.sh)
#              ROBOART_LEROBOT=0     skip (prints so)
#              ROBOART_LEROBOT_WHEELS  where the locked wheels are kept (default ~/.cache/roboart/wheels-lerobot-py312)
# Where no Python 3.12 is found it prints why and exits 0: the main suite does not depend on it.
#
# What is installed: torch 2.13.0 first (PyPI's build: there is no CPU-only 3.12 wheel here, and
# lerobot's torchvision needs a matching torch), then roboart without extras and lerobot with the
# extras the tests use (dataset: LeRobotDatasetMetadata, as lerobot-train reads a dataset; diffusion;
# smolvla: transformers). Not roboart's [lerobot] extra: lerobot[dataset] pins av < 16 where roboart
# pins av 18; these tests do not decode video with roboart.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${ROBOART_LEROBOT_VENV:-.venv-lerobot}
LOCK=${ROBOART_LEROBOT_LOCK:-requirements/lock-lerobot-py312.txt}
REFRESH=0
if [ "${1:-}" = --refresh-lock ]; then REFRESH=1; shift; fi

skip() { echo "lerobot tests skipped: $*" >&2; exit 0; }
[ "${ROBOART_LEROBOT:-1}" = 0 ] && skip "ROBOART_LEROBOT=0"

# python3.12: on PATH (a pyenv shim that is not active for this directory fails to run: try it),
# else a pyenv install of any 3.12.x.
find_python312() {
  local c
  for c in "${ROBOART_PYTHON312:-}" python3.12 "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python3.12; do
    [ -n "$c" ] || continue
    if "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' >/dev/null 2>&1; then
      command -v "$c" 2>/dev/null || echo "$c"
      return 0
    fi
  done
  return 1
}
PY312=$(find_python312) || skip "no Python 3.12 found (python3.12 on PATH, pyenv's, or ROBOART_PYTHON312); lerobot 0.7 needs it"

if [ "$REFRESH" = 1 ]; then VENV="$VENV-refresh"; ROBOART_FRESH=1; fi
if [ "${ROBOART_FRESH:-0}" = 1 ]; then rm -rf "$VENV"; fi
if [ ! -x "$VENV/bin/python" ]; then
  "$PY312" -m venv "$VENV"
fi
PY="$VENV/bin/python"
WANT=(-e . "lerobot[dataset,diffusion,smolvla]>=0.7,<0.8" "pytest>=8.0.2,<10" "pytest-timeout>=2.4,<3")
if [ "$REFRESH" = 1 ]; then
  # torch first and pinned, as scripts/install.sh (here PyPI's build: lerobot's torchvision needs it)
  "$PY" -m pip install -q "torch==2.13.0"
  "$PY" -m pip install -q "torch==2.13.0" "${WANT[@]}"
else
  # The locked wheels (about 4 GB: PyPI's torch is the CUDA build) are kept in a wheelhouse on this
  # machine, fetched once per lock, so that a fresh venv installs from local files.
  WHEELS=${ROBOART_LEROBOT_WHEELS:-$HOME/.cache/roboart/wheels-lerobot-py312}
  STAMP="$WHEELS/.complete-$(sha256sum "$LOCK" | cut -c1-16)"
  if [ ! -f "$STAMP" ]; then
    mkdir -p "$WHEELS"
    grep -vE '^\s*(#|$)' "$LOCK" > "$WHEELS/.requirements.txt"
    "$PY" -m pip download -q --no-deps -d "$WHEELS" -r "$WHEELS/.requirements.txt" "wheel" "setuptools>=77"
    touch "$STAMP"
  fi
  "$PY" -m pip install -q --no-index --find-links "$WHEELS" "torch==2.13.0"
  "$PY" -m pip install -q --no-index --find-links "$WHEELS" -c "$LOCK" "${WANT[@]}"
fi

echo "lerobot tests with $("$PY" -V) in $VENV: $("$PY" -m pip freeze 2>/dev/null \
  | grep -iE '^(torch|lerobot|transformers|diffusers)==' | tr '\n' ' ')"
# offline, as a run is: nothing is fetched from a model hub
if [ "$REFRESH" = 0 ]; then
  HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 exec "$PY" -m pytest -m lerobot "$@" tests/core/test_lerobot_*.py
fi
HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 "$PY" -m pytest -m lerobot -q tests/core/test_lerobot_*.py
{ echo "# The tested set for the lerobot tests (scripts/test_lerobot.sh): $("$PY" -V), $(uname -m) Linux, $(date -u +%Y-%m-%d)."
  echo "# Made by resolving  torch==2.13.0 -e . 'lerobot[dataset,diffusion,smolvla]>=0.7,<0.8' pytest  in a fresh 3.12 venv"
  echo "# and pip freeze (roboart itself left out). Refresh: bash scripts/test_lerobot.sh --refresh-lock"
  "$PY" -m pip freeze --exclude-editable | grep -v '^-e '; } > "$LOCK"
echo "tests passed; $LOCK rewritten"
