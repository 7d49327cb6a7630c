#!/usr/bin/env bash
# Create .venv (if needed) and install sportspose with the extras given as arguments.
# Usage: bash scripts/setup.sh [EXTRA ...]   e.g.  bash scripts/setup.sh test
# With the 'test' or 'blazepose' extra it also installs, without their dependencies (which
# clash with opencv-python-headless), the wheels that only ship files the detection needs:
# mediapipe 0.10.21 (BlazePose .tflite models) and, for 'test', sports2d 0.8.34 (demo video).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
extras=$(IFS=,; echo "$*")
if [ -n "$extras" ]; then
  .venv/bin/python -m pip install -q -e ".[$extras]"
else
  .venv/bin/python -m pip install -q -e .
fi
files_only=()
case " $* " in *" test "*|*" blazepose "*) files_only+=("mediapipe==0.10.21") ;; esac
case " $* " in *" test "*) files_only+=("sports2d==0.8.34") ;; esac
if [ ${#files_only[@]} -gt 0 ]; then
  .venv/bin/python -m pip install -q --no-deps "${files_only[@]}"
fi
