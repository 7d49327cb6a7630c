#!/usr/bin/env bash
# Create .venv (if needed) and install sportspose with the extras given as arguments, at the
# versions the suite passed with (constraints.txt, pip's -c: the pins apply to everything pip
# installs here, while pyproject.toml keeps ranges for people who install sportspose elsewhere).
# Usage: bash scripts/setup.sh [EXTRA ...]   e.g.  bash scripts/setup.sh test
# SPORTSPOSE_CONSTRAINTS=FILE uses another constraints file (scripts/check-latest.sh passes an empty one).
# With the 'test' extra it also installs, without their dependencies (which
# clash with opencv-python-headless), the wheels that only ship files the detection needs:
# mediapipe 0.10.21 (BlazePose .tflite models) and, for 'test', sports2d 0.8.34 (demo video).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${SPORTSPOSE_VENV:-.venv}
CONSTRAINTS=${SPORTSPOSE_CONSTRAINTS:-constraints.txt}
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
pin=()
[ -s "$CONSTRAINTS" ] && pin=(-c "$CONSTRAINTS")
"$VENV/bin/python" -m pip install -q --upgrade pip "${pin[@]}"
extras=$(IFS=,; echo "$*")
if [ -n "$extras" ]; then
  "$VENV/bin/python" -m pip install -q "${pin[@]}" -e ".[$extras]"
else
  "$VENV/bin/python" -m pip install -q "${pin[@]}" -e .
fi
files_only=()
case " $* " in *" test "*) files_only+=("mediapipe==0.10.21") ;; esac   # the tests compare the shipped models with it
case " $* " in *" test "*) files_only+=("sports2d==0.8.34") ;; esac
if [ ${#files_only[@]} -gt 0 ]; then
  "$VENV/bin/python" -m pip install -q --no-deps "${files_only[@]}"
fi
