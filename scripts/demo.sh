#!/usr/bin/env bash
# The main job of the README: sets up .venv, then runs the demo and writes its report to
# ${1:-out/demo}. Until the SIPTraj demo lands this is the kinprior example (smoothing noisy
# tracks of known motion, with a report and a plot).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m kinprior.example --out "${1:-out/demo}"
