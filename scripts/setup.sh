#!/usr/bin/env bash
# One idempotent setup path: creates .venv when absent or when the requirements changed, installs
# the pinned requirements and trpl_ros in editable mode. Fast (a hash check) when nothing changed.
# `setup.sh --check` only reports whether the venv is up to date (exit 1 if not).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${TRPL_VENV:-.venv}
PY=${PYTHON:-python3}
STAMP="$VENV/.trpl_ros_setup_stamp"

want=$(cat requirements.txt requirements-dev.txt requirements.lock setup.py setup.cfg package.xml \
       scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x "$VENV/bin/python" ]; then
  echo "setup: $VENV is up to date"
  exit 0
fi

start=$(date +%s)
if [ "${1:-}" = "--check" ]; then
  echo "setup: $VENV is out of date (run: make setup)"
  exit 1
fi
# An existing venv is updated in place rather than rebuilt, so processes using it keep working.
if ! "$VENV/bin/python" -c "import sys; sys.exit(sys.version_info[:2] != (3, 11))" 2>/dev/null; then
  rm -rf "$VENV"
  echo "setup: creating $VENV with $($PY --version)"
  "$PY" -m venv "$VENV"
else
  echo "setup: requirements or package metadata changed; updating $VENV"
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  -r requirements-dev.txt -c requirements.lock 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
# The CPU torch build must be the one installed: a CUDA build means the pin was bypassed.
"$VENV/bin/python" - <<'PYCHECK'
import torch, sys
if torch.version.cuda is not None:
    sys.exit(f"setup: a CUDA build of torch ({torch.__version__}) was installed; expected the CPU build 2.13.0+cpu")
PYCHECK
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation --no-deps -e .
echo "$want" > "$STAMP"
echo "setup: done in $(( $(date +%s) - start )) s"
