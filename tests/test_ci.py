""".ci/run: a browser that cannot be installed fails CI instead of skipping the screenshot test."""
import os
import shutil
import subprocess
from pathlib import Path

import pytest

CI_RUN = Path(__file__).resolve().parents[1] / ".ci" / "run"


@pytest.fixture
def sandbox(tmp_path):
    """A copy of .ci/run beside a stub scripts/test.sh, and a PATH with only the tools it needs."""
    (tmp_path / ".ci").mkdir()
    shutil.copy(CI_RUN, tmp_path / ".ci" / "run")
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "test.sh").write_text('echo "tests ran with CI=$CI $*"\n')
    (tmp_path / "scripts" / "typecheck.sh").write_text('echo "types checked"\n')
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("bash", "dirname"):
        (bin_dir / tool).symlink_to(shutil.which(tool))
    return tmp_path, bin_dir


def _tool(bin_dir, name, body):
    path = bin_dir / name
    path.write_text(f"#!{shutil.which('bash')}\n{body}\n")
    path.chmod(0o755)


def _run(root, bin_dir):
    env = {"PATH": str(bin_dir), "HOME": str(root)}
    return subprocess.run([str(bin_dir / "bash"), str(root / ".ci" / "run"), "-q"], env=env, cwd=root,
                          capture_output=True, text=True, timeout=60)


def test_ci_fails_when_chromium_cannot_be_installed(sandbox):
    root, bin_dir = sandbox
    _tool(bin_dir, "apt-get", "exit 100")                        # no network, no package
    proc = _run(root, bin_dir)
    assert proc.returncode == 1 and "tests ran" not in proc.stdout
    assert "ci: chromium could not be installed" in proc.stderr


def test_ci_fails_without_apt_get(sandbox):
    root, bin_dir = sandbox
    proc = _run(root, bin_dir)
    assert proc.returncode == 1 and "tests ran" not in proc.stdout
    assert "no apt-get to install it" in proc.stderr


def test_ci_fails_when_the_install_leaves_no_browser(sandbox):
    root, bin_dir = sandbox
    _tool(bin_dir, "apt-get", "exit 0")                          # "succeeds" but installs nothing
    proc = _run(root, bin_dir)
    assert proc.returncode == 1 and "tests ran" not in proc.stdout


def test_ci_runs_the_tests_with_ci_set_once_chromium_is_there(sandbox):
    root, bin_dir = sandbox
    _tool(bin_dir, "apt-get", f"echo installed >> {root / 'log'}; printf '#!/bin/sh\\n' > {bin_dir / 'chromium'}; "
                              f"{shutil.which('chmod')} +x {bin_dir / 'chromium'}")
    proc = _run(root, bin_dir)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[:2] == ["tests ran with CI=true -q", "types checked"]   # arguments pass through
    assert (root / "log").read_text().count("installed") == 2             # update, then install
    assert os.access(bin_dir / "chromium", os.X_OK)
