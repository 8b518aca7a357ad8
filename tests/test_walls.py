"""The house's walls, checked on the import statements of every module.

Film (``framelets/``) never imports Geometry — from ``pipeline`` only the shared I/O and errors;
Geometry never imports Charts (``contour/``) or Face; Charts never imports Face. Face: the modules
that orchestrate the others."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = {"pipeline.io.files", "pipeline.errors"}
FACE = {"cli", "batch", "reduce", "fromscans", "measure", "measure_plots", "render", "regression", "sitecheck_cli", "adjust_site"}


def _imports(path):
    """Absolute names of the modules a file imports (relative imports resolved)."""
    pkg = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}
    return out


def _files(pkg):
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", _files("framelets"), ids=lambda p: p.name)
def test_film_never_imports_geometry(path):
    bad = {m for m in _imports(path) if m.startswith("pipeline") and m not in SHARED
           and not any(m.startswith(s + ".") for s in SHARED)}
    assert not bad, bad


@pytest.mark.parametrize("path", [p for p in _files("pipeline") if p.stem not in FACE], ids=lambda p: str(p.relative_to(ROOT)))
def test_geometry_never_imports_charts_or_face(path):
    bad = {m for m in _imports(path) if m.startswith("contour")
           or (m.startswith("pipeline.") and m.split(".")[1] in FACE)}
    assert not bad, bad


@pytest.mark.parametrize("path", _files("contour"), ids=lambda p: p.name)
def test_charts_never_import_face(path):
    bad = {m for m in _imports(path) if m.startswith("pipeline.") and m.split(".")[1] in FACE}
    assert not bad, bad


def test_the_check_sees_an_import():
    # the checker itself: a relative import is resolved to its absolute module
    assert "pipeline.io.files" in _imports(ROOT / "framelets" / "render.py")
