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
    (tmp_path / "scripts" / "lint.sh").write_text('echo "linted"\n')
    (tmp_path / "scripts" / "docs.sh").write_text('echo "docs built"\n')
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
    assert proc.stdout.split("\n")[:4] == ["tests ran with CI=true -q", "types checked", "linted",   # arguments pass
                                          "docs built"]                                               # through
    assert (root / "log").read_text().count("installed") == 2             # update, then install
    assert os.access(bin_dir / "chromium", os.X_OK)


SETUP = Path(__file__).resolve().parents[1] / "scripts" / "setup.sh"


def _fake_python(path, log):
    """A stand-in interpreter: '-m venv DIR' makes DIR/bin/python (itself), anything else is logged."""
    path.write_text(f"""#!{shutil.which('bash')}
if [ "$1 $2" = "-m venv" ]; then mkdir -p "$3/bin"; cp "$0" "$3/bin/python"; exit 0; fi
echo "$*" >> {log}
""")
    path.chmod(0o755)


@pytest.mark.parametrize("extras", [[], ["test"]])
def test_setup_installs_every_package_from_the_constraints_file(tmp_path, extras):
    (tmp_path / "scripts").mkdir()
    shutil.copy(SETUP, tmp_path / "scripts" / "setup.sh")
    (tmp_path / "constraints.txt").write_text("numpy==2.4.6\n")
    log = tmp_path / "pip.log"
    _fake_python(tmp_path / "python", log)
    env = {"PATH": os.environ["PATH"], "PYTHON": str(tmp_path / "python")}
    proc = subprocess.run(["bash", str(tmp_path / "scripts" / "setup.sh"), *extras], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    installs = [line for line in log.read_text().splitlines() if line.startswith("-m pip install")]
    pinned = [line for line in installs if "-c constraints.txt" in line]
    unpinned = [line for line in installs if line not in pinned]
    # the project and pip itself come from the constraints; only --no-deps file wheels name their own version
    assert any("-e ." in line for line in pinned) and any("--upgrade pip" in line for line in pinned)
    assert all("--no-deps" in line and "==" in line for line in unpinned)
    assert bool(unpinned) == bool(extras)


def test_the_constraints_file_pins_every_runtime_test_and_docs_dependency():
    import re
    import tomllib
    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    wanted = project["dependencies"] + extras["test"] + extras["docs"]
    pinned = {re.match(r"[A-Za-z0-9_.\-]+", line)[0].lower().replace("_", "-")
              for line in (root / "constraints.txt").read_text().splitlines() if "==" in line}
    names = {re.match(r"[A-Za-z0-9_.\-]+", spec)[0].lower().replace("_", "-") for spec in wanted}
    assert names - pinned == set()


def test_the_pinned_versions_satisfy_pyprojects_ranges():
    """A fresh install (constraints.txt) lies inside pyproject's ranges, and every range has a lower bound."""
    import tomllib

    from packaging.requirements import Requirement
    from packaging.version import Version
    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    pinned = {}
    for line in (root / "constraints.txt").read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            name, version = line.split("==")
            pinned[name.lower().replace("_", "-")] = Version(version)
    specs = project["dependencies"] + [s for extra in project["optional-dependencies"].values() for s in extra]
    for spec in map(Requirement, specs):
        tested = pinned[spec.name.lower().replace("_", "-")]
        assert spec.specifier.contains(tested), (spec, tested)
        assert any(s.operator == ">=" for s in spec.specifier), spec


def test_every_package_folder_is_listed_for_installation():
    """pyproject lists the sub-packages by hand (package-dir maps the top-level folders), so a new
    folder left out would be missing from every non-editable install."""
    import tomllib
    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"sportspose." + ".".join(init.parent.relative_to(root).parts)
             for top in ("protocols", "pipeline", "qa") for init in (root / top).rglob("__init__.py")}
    assert found - listed == set()
