#!/usr/bin/env bash
# ruff check with the configuration in pyproject.toml ([tool.ruff]). Needs the 'test' extra.
set -euo pipefail
cd "$(dirname "$0")/.."
exec "${SPORTSPOSE_VENV:-.venv}/bin/python" -m ruff check .
