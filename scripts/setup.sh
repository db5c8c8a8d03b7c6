#!/usr/bin/env bash
# Set up neuroflip in ./.venv (idempotent): the CPU build of torch first where this
# machine has it, then the package with its test tools.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip >/dev/null 2>&1 || true
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  # 2.13.0 is the CPU build that lies on this machine's disk; elsewhere any torch>=2.3 will do
  .venv/bin/python -m pip install -q --disable-pip-version-check "torch==2.13.0" \
    || .venv/bin/python -m pip install -q --disable-pip-version-check "torch>=2.3"
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev]"
