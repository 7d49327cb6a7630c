#!/usr/bin/env bash
# Set up .venv and run the demo on the bundled sample session (data_samples/).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/sportspose demo "$@"
