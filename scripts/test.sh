#!/usr/bin/env bash
# Sets up the project (scripts/setup.sh), installs the headless browser used by the replay
# page test, lints, and runs the whole test suite. This is the README's test command and
# what CI runs.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
if [ -x scripts/install_browser.sh ]; then
  ./scripts/install_browser.sh
fi
.venv/bin/ruff check .
.venv/bin/mypy  # the files pyproject.toml names
.venv/bin/python -m pytest -p no:cacheprovider
