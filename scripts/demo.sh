#!/usr/bin/env bash
# The main job of the README: sets up .venv, then runs the demo and writes its report to
# ${1:-out/demo}: generates the synthetic benchmark, trains the cpu preset, evaluates it against
# constant velocity, audits and projects its predictions (report.md, metrics.json, PNG plots).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# the compiled rollout step's kernels, made by setup.sh (siptraj warm-compile)
export TORCHINDUCTOR_CACHE_DIR=${TORCHINDUCTOR_CACHE_DIR:-$PWD/.venv/torchinductor}
exec .venv/bin/python -m siptraj demo --out "${1:-out/demo}"
