#!/usr/bin/env bash
# The test command of the README: sets up .venv, lints (ruff, configured in pyproject.toml), then
# runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
exec .venv/bin/python -m pytest -q "$@"
