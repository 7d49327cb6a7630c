#!/usr/bin/env bash
# What would the newest releases break? Installs sportspose[test] without constraints.txt
# into a temporary venv (the newest releases pyproject.toml's ranges admit), runs the test
# suite, the typecheck and ruff there, and prints which versions differ from constraints.txt
# and which step failed. It informs: it always exits 0 and is not part of CI.
# After a clean run, scripts/freeze-constraints.sh in that venv's place would pin the new set.
set -uo pipefail
cd "$(dirname "$0")/.."
venv=$(mktemp -d)/venv
trap 'rm -rf "$(dirname "$venv")"' EXIT
empty=$(mktemp); trap 'rm -rf "$(dirname "$venv")" "$empty"' EXIT
echo "check-latest: installing the newest releases into $venv"
if ! SPORTSPOSE_VENV="$venv" SPORTSPOSE_CONSTRAINTS="$empty" bash scripts/setup.sh test; then
  echo "check-latest: BROKEN: the install itself failed"; exit 0
fi
echo "check-latest: versions that differ from constraints.txt (pinned -> newest):"
"$venv/bin/python" - <<'PY'
import re, subprocess, sys
pinned = {}
for line in open("constraints.txt"):
    m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)", line)
    if m:
        pinned[m[1].lower().replace("_", "-")] = m[2]
out = subprocess.run([sys.executable, "-m", "pip", "list", "--format=freeze"], capture_output=True, text=True).stdout
seen = 0
for line in out.splitlines():
    name, _, version = line.partition("==")
    key = name.lower().replace("_", "-")
    if key in ("sportspose", "setuptools"):
        continue
    if pinned.get(key) != version:
        seen += 1
        print(f"  {name}: {pinned.get(key, '(not pinned)')} -> {version}")
print("  (none)" if not seen else f"  {seen} package(s)")
PY
status=()
SPORTSPOSE_VENV="$venv" "$venv/bin/python" -m pytest -q -x -W error::RuntimeWarning -p no:cacheprovider >"$venv.pytest.log" 2>&1 \
  && status+=("tests: pass") || { status+=("tests: BROKEN"); tail -30 "$venv.pytest.log"; }
SPORTSPOSE_VENV="$venv" bash scripts/typecheck.sh >"$venv.mypy.log" 2>&1 \
  && status+=("typecheck: pass") || { status+=("typecheck: BROKEN"); cat "$venv.mypy.log"; }
SPORTSPOSE_VENV="$venv" bash scripts/lint.sh >"$venv.ruff.log" 2>&1 \
  && status+=("ruff: pass") || { status+=("ruff: BROKEN"); tail -20 "$venv.ruff.log"; }
printf 'check-latest: %s\n' "${status[@]}"
exit 0
