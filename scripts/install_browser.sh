#!/usr/bin/env bash
# Installs the headless browser for the replay-page test (tests/experiments/test_browser.py):
# Debian's chromium and its chromedriver, via apt. Idempotent: does nothing when both exist.
# Needs root (or sudo) and apt; elsewhere it says why and exits 0, and that test skips.
set -euo pipefail
have() { command -v "$1" >/dev/null 2>&1; }
if have chromium && have chromedriver; then
  exit 0
fi
if ! have apt-get; then
  echo "install_browser.sh: no apt-get here; install chromium and chromedriver by hand" >&2
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  if have sudo; then SUDO="sudo"; else
    echo "install_browser.sh: not root and no sudo; skipping the browser install" >&2
    exit 0
  fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq chromium chromium-driver >/dev/null
have chromium && have chromedriver
