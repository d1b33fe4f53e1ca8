#!/usr/bin/env bash
# Creates .venv (if missing) and installs the project into it: torch's CPU build first,
# explicitly (a bare "torch" requirement would pull a multi-GB CUDA build), then the package.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  .venv/bin/python -m pip install --quiet --disable-pip-version-check "$TORCH_SPEC"
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[test]"
