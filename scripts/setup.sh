#!/usr/bin/env bash
# Creates .venv and installs agvmarl with every extra and its test tools (".[dev]"), with the
# versions CI tests pinned by constraints/ci.txt. Idempotent; used by the README and CI.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -c constraints/ci.txt -e ".[dev]"
