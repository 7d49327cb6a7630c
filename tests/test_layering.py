"""DESIGN.md's one direction of imports: protocols <- pipeline <- qa (qa may import both, pipeline only
protocols, protocols neither), checked on every import statement of the sources, lazy ones included."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MAY_NOT_IMPORT = {"protocols": ("sportspose.pipeline", "sportspose.qa"), "pipeline": ("sportspose.qa",)}


def imported_modules(path, source=None):
    """Absolute module names imported anywhere in ``path`` (relative imports resolved)."""
    package = ["sportspose", *path.relative_to(ROOT).with_suffix("").parts[:-1]]
    source = path.read_text(encoding="utf-8") if source is None else source
    for node in ast.walk(ast.parse(source, filename=str(path))):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else []))
            elif node.module:
                yield node.module


@pytest.mark.parametrize("layer", sorted(MAY_NOT_IMPORT))
def test_imports_go_one_way(layer):
    files = sorted((ROOT / layer).rglob("*.py"))
    assert len(files) > 5
    wrong = [f"{f.relative_to(ROOT)} imports {m}" for f in files for m in imported_modules(f)
             if m.startswith(MAY_NOT_IMPORT[layer])]
    assert not wrong, "\n".join(wrong)


def test_the_check_sees_lazy_and_relative_imports():
    source = "def f():\n    from ...qa.cli import main\n    import sportspose.qa.synth\n"
    found = list(imported_modules(ROOT / "pipeline" / "io" / "probe.py", source))
    assert found == ["sportspose.qa.cli", "sportspose.qa.synth"]


LAYERS = ("protocols", "pipeline", "qa")


def private_imports(path, source=None):
    """``from M import _x`` (and ``import M._x``) of another module's private name in ``path``:
    yields "module._name" for each. Dunder names (``__version__``) are public."""
    package = ["sportspose", *path.relative_to(ROOT).with_suffix("").parts[:-1]]
    source = path.read_text(encoding="utf-8") if source is None else source
    for node in ast.walk(ast.parse(source, filename=str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                module = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if not module.startswith("sportspose"):
                continue
            for alias in node.names:
                if _private(alias.name):
                    yield f"{module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("sportspose") and any(_private(p) for p in alias.name.split(".")):
                    yield alias.name


def _private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_no_module_imports_another_modules_private_names():
    files = sorted(f for layer in LAYERS for f in (ROOT / layer).rglob("*.py"))
    assert len(files) > 50
    wrong = [f"{f.relative_to(ROOT)} imports {name}" for f in files for name in private_imports(f)]
    assert not wrong, "\n".join(wrong)


def test_the_private_import_check_sees_every_form():
    source = ("from sportspose.qa.validation.report import _table, html\n"
              "def f():\n    from .plots import _png\n    from . import _impl\n"
              "import sportspose.pipeline._internal.x\nfrom numpy import _core\n"
              "from sportspose import __version__\n")
    found = list(private_imports(ROOT / "qa" / "validation" / "camera_report.py", source))
    assert sorted(found) == ["sportspose.pipeline._internal.x", "sportspose.qa.validation._impl",
                             "sportspose.qa.validation.plots._png", "sportspose.qa.validation.report._table"]
