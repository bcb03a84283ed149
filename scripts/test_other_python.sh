#!/usr/bin/env bash
# Installs agvmarl (not editable) into a fresh venv of another Python and runs the tests that
# install can run, against the installed copy. Not part of CI, which tests the Python of
# scripts/setup.sh.
#
#   scripts/test_other_python.sh PYVERSION [full]
#
# PYVERSION: 3.12, 3.13.0, …: pyenv's ${PYENV_ROOT:-~/.pyenv}/versions/PYVERSION* (the
#   newest match), else python$PYVERSION on PATH.
# Without `full`: the base install (no extras: no torch, TensorBoard, matplotlib, Pillow, Ray)
#   and the tests of the simulator, the PettingZoo and Gymnasium envs, the planners and the
#   packaging (none of them needs an extra).
# With `full`: ".[dev]" with constraints/ci.txt and the whole suite. It needs a torch 2.13.0
#   wheel for that Python that is not the multi-GB CUDA build (PIP_FIND_LINKS=DIR or
#   PIP_EXTRA_INDEX_URL=… pointing at a CPU wheel, as for scripts/setup.sh).
# The venv is ${VENV:-/tmp/agvmarl-pyPYVERSION}, made anew each time.
set -euo pipefail
cd "$(dirname "$0")/.."
VERSION=${1:?usage: scripts/test_other_python.sh PYVERSION [full]}
MODE=${2:-base}

PY=$(ls -d "${PYENV_ROOT:-$HOME/.pyenv}/versions/$VERSION"*/bin/python 2>/dev/null | sort -V | tail -1 || true)
if [ -z "$PY" ] && "python$VERSION" --version >/dev/null 2>&1; then  # a pyenv shim may not run
  PY=$(command -v "python$VERSION")
fi
if [ -z "$PY" ]; then
  echo "no Python $VERSION: neither a pyenv version $VERSION* nor a working python$VERSION" >&2
  exit 2
fi
VENV=${VENV:-/tmp/agvmarl-py$VERSION}
echo "Python: $PY ($("$PY" --version)); venv: $VENV"
rm -rf "$VENV"
"$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null

if [ "$MODE" = full ]; then
  "$VENV/bin/python" -m pip install -q -c constraints/ci.txt ".[dev]"
  "$VENV/bin/pytest" -p no:cacheprovider
  exit
fi

"$VENV/bin/python" -m pip install -q . pytest hypothesis
"$VENV/bin/python" -m pip list 2>/dev/null | grep -iE '^(torch|tensorboard|matplotlib|pillow|ray|rich) ' \
  && { echo "an extra's package got installed with the base install" >&2; exit 1; }
# The pytest script, not `python -m pytest`: the repository root stays off sys.path, so the
# tests import the installed agvmarl.
"$VENV/bin/pytest" -p no:cacheprovider \
  tests/sim tests/planners tests/test_gym_env.py tests/test_packaging.py tests/test_imports.py
