#!/usr/bin/env bash
# Set up .venv with the test extras and run the whole test suite.
# A RuntimeWarning (a silent NaN mean, say) fails the run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test
exec "${SPORTSPOSE_VENV:-.venv}/bin/python" -m pytest -W error::RuntimeWarning "$@"
