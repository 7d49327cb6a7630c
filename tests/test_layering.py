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
