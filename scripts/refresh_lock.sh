#!/usr/bin/env bash
# Refresh requirements/lock.txt: a fresh venv, the newest releases inside pyproject.toml's ranges,
# the full test suite, and only if it passes, the exact versions written to the lock with their hashes.
#
#   bash scripts/refresh_lock.sh            newest in range -> test -> write requirements/lock.txt
#   bash scripts/refresh_lock.sh --floor    requirements/floor.txt (the lower bounds) -> test; writes nothing
#
# Environment: ROBOART_REFRESH_VENV  the throw-away venv (default /tmp/roboart-refresh-venv)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${ROBOART_REFRESH_VENV:-/tmp/roboart-refresh-venv}
if [ "${1:-}" = "--floor" ]; then
  ROBOART_VENV="$VENV" ROBOART_FRESH=1 ROBOART_LOCK=requirements/floor.txt bash scripts/test.sh -q -p no:cacheprovider
  echo "floor: the suite passed on requirements/floor.txt"
  exit 0
fi

ROBOART_VENV="$VENV" ROBOART_FRESH=1 ROBOART_LOCK=none bash scripts/test.sh -q -p no:cacheprovider
{
  echo "# The tested set: exact versions the whole test suite passed on (Python $("$VENV/bin/python" -c 'import platform; print(platform.python_version())'), $(uname -m), $(date -u +%Y-%m-%d))."
  echo "# Written by scripts/refresh_lock.sh; install with: bash scripts/install.sh [EXTRAS] (dev: pip install --require-hashes)."
  echo "# Hashes (scripts/hash_lock.py): of the file pip picks for CPython 3.11 on Linux x86_64."
  echo "# torch is installed first by scripts/install.sh (torch==2.13.0, CPU build); its line is here for the record."
  # the project itself is not a constraint; torch's local label (+cpu) is dropped so that the CUDA build satisfies it too
  "$VENV/bin/python" -m pip freeze --all --exclude-editable | grep -viE '^(pip|roboart)==' | sed -E 's/^(torch==[^+]+)\+.*/\1/' | LC_ALL=C sort -f
} > requirements/lock.txt.new
# every pin's sha256 (of the file pip picks here): scripts/install.sh dev installs with --require-hashes
"$VENV/bin/python" scripts/hash_lock.py requirements/lock.txt.new
mv requirements/lock.txt.new requirements/lock.txt
echo "wrote requirements/lock.txt ($(grep -vc '^#' requirements/lock.txt) packages)"
