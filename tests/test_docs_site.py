"""The docs site's sources agree with the tree: every API page names a module that exists, every page is in the nav.

The build itself (mkdocs --strict, scripts/docs.sh) runs in .ci/run; these checks need no mkdocs.
"""
import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
PACKAGES = {"protocols": ROOT / "protocols", "pipeline": ROOT / "pipeline", "qa": ROOT / "qa"}


def _nav_pages(nav):
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            yield from _nav_pages(value)
        else:
            yield value


def test_every_api_page_names_a_module_of_the_tree():
    named = []
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        for module in re.findall(r"^::: (sportspose\.[\w.]+)$", page.read_text(encoding="utf-8"), flags=re.M):
            _, package, *rest = module.split(".")
            path = PACKAGES[package].joinpath(*rest)
            assert path.with_suffix(".py").is_file() or (path / "__init__.py").is_file(), f"{page.name}: {module}"
            named.append(module)
    assert len(named) == len(set(named)) > 20
    # the entry points the README's Python API shows are documented
    for module in ("sportspose.protocols.session", "sportspose.pipeline.camera.group",
                   "sportspose.pipeline.reconstruction.reconstruct", "sportspose.pipeline.io.arrays",
                   "sportspose.qa.validation.workbench"):
        assert module in named


def test_every_page_is_in_the_nav_and_the_build_is_strict():
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    nav = set(_nav_pages(CONFIG["nav"]))
    assert nav <= pages, nav - pages
    assert pages - nav == set(), pages - nav
    assert CONFIG["strict"] is True and CONFIG["site_dir"] == "site"
    handler = CONFIG["plugins"][1]["mkdocstrings"]["handlers"]["python"]
    assert handler["options"]["docstring_style"] == "numpy"
    assert "/site/" in (ROOT / ".gitignore").read_text().splitlines()


def test_the_layout_map_names_every_module():
    """docs/architecture.md's map stays true to the tree: each module (bar the one-per-command CLI modules)
    is named in it."""
    import re
    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "architecture.md").read_text(encoding="utf-8")
    words = set(re.findall(r"\w+", text))
    modules = {p for top in ("protocols", "pipeline", "qa") for p in (root / top).rglob("*.py")
               if p.stem not in ("__init__", "__main__") and not p.stem.endswith("_cmd")}
    assert sorted(str(p.relative_to(root)) for p in modules if p.stem not in words) == []
