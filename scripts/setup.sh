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
# the package (editable) and its dependencies; again only when pyproject.toml changed (a stamp in
# .venv names its hash) or the packages do not import, so a set-up .venv costs no pip run
STAMP=".venv/.installed-$(sha1sum pyproject.toml | cut -c1-16)"
if [ ! -f "$STAMP" ] || [ ! -x .venv/bin/ruff ] || ! .venv/bin/python -c "import kinprior, siptraj, pytest, hypothesis" >/dev/null 2>&1; then
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[test]"
  rm -f .venv/.installed-*
  touch "$STAMP"
fi
# The demo trains with the bounded rollout's step compiled (torch.compile): compile it once here into
# a cache inside .venv, keyed by torch's version and the sources the compiled step is made of, so a
# demo run reads the kernels instead of spending about a minute of its training budget compiling.
export TORCHINDUCTOR_CACHE_DIR=${TORCHINDUCTOR_CACHE_DIR:-$PWD/.venv/torchinductor}
KEY=$(cat kinprior/dynamics/rollout.py kinprior/dynamics/rollout_step.py kinprior/kinematics/definitions.py siptraj/config.py | sha1sum | cut -c1-16)
KEY="$KEY-$(.venv/bin/python -c 'import torch; print(torch.__version__)')"
if [ ! -f "$TORCHINDUCTOR_CACHE_DIR/.warm-$KEY" ]; then
  mkdir -p "$TORCHINDUCTOR_CACHE_DIR"
  if .venv/bin/python -m siptraj warm-compile --preset cpu --batch-size 32; then
    touch "$TORCHINDUCTOR_CACHE_DIR/.warm-$KEY"
  else  # e.g. no C++ compiler: the demo then trains with the eager step (compile_rollout falls back)
    echo "setup: siptraj warm-compile failed; the demo will train without the compiled rollout step" >&2
  fi
fi
