#!/usr/bin/env bash
# README command 2 and CI: install the tested set into the venv (.venv, or $ROBOART_VENV), then run
# the test suite with that venv's Python. Arguments go to pytest.
#
# Then the tests against LeRobot itself in a Python 3.12 venv (scripts/test_lerobot.sh; skipped with
# a printed reason where there is no Python 3.12, or with ROBOART_LEROBOT=0). The exit status is
# non-zero if either run fails.
#
# Environment: as scripts/install.sh (ROBOART_VENV, ROBOART_LOCK, ROBOART_FRESH=1 for a new venv)
# and scripts/test_lerobot.sh (ROBOART_LEROBOT, ROBOART_LEROBOT_VENV, ...).
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/install.sh dev
PY="${ROBOART_VENV:-.venv}/bin/python"
LOCK=${ROBOART_LOCK:-requirements/lock.txt}
# tests/packaging/test_dependency_ranges.py checks that the installed set is exactly this file
if [ "$LOCK" != none ]; then export ROBOART_EXPECT_LOCK="$LOCK"; fi

# The browser test drives Debian's Chromium through Playwright (playwright cannot download browsers here).
if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null 2>&1; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
    || echo "warning: could not install chromium; browser tests will be skipped" >&2
fi

echo "testing with $("$PY" -V) in ${ROBOART_VENV:-.venv}: $("$PY" -m pip freeze 2>/dev/null \
  | grep -iE '^(torch|numpy|rerun-sdk|viser|diffusers|transformers)==' | tr '\n' ' ')"
rc=0
"$PY" -m pytest "$@" || rc=$?
lerobot_rc=0
bash scripts/test_lerobot.sh -q -ra || lerobot_rc=$?
if [ "$lerobot_rc" != 0 ]; then echo "the lerobot tests failed (exit $lerobot_rc)" >&2; fi
if [ "$rc" = 0 ]; then rc=$lerobot_rc; fi
exit "$rc"
