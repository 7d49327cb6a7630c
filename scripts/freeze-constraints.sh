#!/usr/bin/env bash
# Write constraints.txt from .venv after the suite and the typecheck passed in it
# (bash scripts/test.sh && bash scripts/typecheck.sh). setuptools is left out: it is
# the build backend, which pip installs in an isolated build environment.
set -euo pipefail
cd "$(dirname "$0")/.."
{
  echo "# The versions the test suite and the typecheck passed with ($(.venv/bin/python -c 'import platform; print("Python", platform.python_version(), platform.system(), platform.machine())'), $(date +%F))."
  echo "# scripts/setup.sh installs with 'pip install -c constraints.txt', so a fresh machine gets these."
  echo "# pyproject.toml keeps ranges for library users; scripts/check-latest.sh shows what newer releases break."
  echo "# Regenerate after a passing run: scripts/freeze-constraints.sh"
  .venv/bin/python -m pip list --format=freeze | grep -v -i -E '^(sportspose|setuptools)=='
} > constraints.txt.tmp
mv constraints.txt.tmp constraints.txt
echo "wrote constraints.txt ($(grep -vc '^#' constraints.txt) packages)"
