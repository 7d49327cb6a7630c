"""Start-up of the command line: building the parser (``sportspose --help``) imports nothing heavy.

Each check runs in a fresh interpreter, as the console script does, so that what the rest of the
test session imported does not hide an import.
"""
import json
import subprocess
import sys

import pytest

HEAVY = ("pandas", "matplotlib", "scipy.signal", "scipy", "cv2", "tqdm", "ezc3d", "onnxruntime",
         "sportspose.pipeline.reconstruction.reconstruct", "sportspose.qa.validation.report")

_PROBE = """
import json, sys
{code}
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)))
"""


def _heavy_modules_after(code):
    out = subprocess.run([sys.executable, "-c", _PROBE.format(code=code, heavy=HEAVY)], capture_output=True,
                         text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_importing_the_cli_imports_nothing_heavy():
    assert _heavy_modules_after("import sportspose.qa.cli") == []


def test_building_the_parser_imports_nothing_heavy():
    assert _heavy_modules_after("from sportspose.qa.cli import build_parser\nbuild_parser()") == []


@pytest.mark.parametrize("command", ["reconstruct", "qa", "stats", "synth", "check-cameras"])
def test_command_help_imports_nothing_heavy(command):
    # A command's --help builds every parser and prints one; the work's modules load in run() only.
    code = ("from sportspose.qa.cli import main\n"
            f"try:\n    main([{command!r}, '--help'])\nexcept SystemExit:\n    pass")
    assert _heavy_modules_after(code) == []


def test_the_probe_sees_a_heavy_import():
    # The check itself can fail: running a command's work does import them.
    assert "pandas" in _heavy_modules_after("import sportspose.qa.validation.tables")
