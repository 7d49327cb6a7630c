#!/usr/bin/env bash
# Static types: mypy --strict on sportspose.protocols (the typed public vocabulary), plain
# mypy on sportspose.pipeline and sportspose.qa. The three folders become the one namespace
# sportspose.* only when installed (pyproject's package-dir), and mypy reads sources, so it
# is given that namespace as links in a temporary folder. Needs the 'test' extra (mypy).
set -euo pipefail
cd "$(dirname "$0")/.."
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/sportspose"
for pkg in protocols pipeline qa; do ln -s "$PWD/$pkg" "$tree/sportspose/$pkg"; done
export MYPYPATH="$tree"
"${SPORTSPOSE_VENV:-.venv}/bin/python" -m mypy --strict -p sportspose.protocols
"${SPORTSPOSE_VENV:-.venv}/bin/python" -m mypy -p sportspose.pipeline -p sportspose.qa
