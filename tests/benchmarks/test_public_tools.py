"""benchmarks/doc_markers.py and benchmarks/significance.py, the repository's two public tool modules
(benchmarks/__init__.py): they depend on no house that imports them, and no script reaches them through
``sys.path``."""

import ast
import sys
from pathlib import Path

import pytest

from tests.benchmarks.scripts import BENCHMARKS, ROOT

TOOLS = ("doc_markers", "significance")


def _imported_roots(path: Path) -> set[str]:
    """The top-level names of every module ``path`` imports (``a`` of ``import a.b`` and ``from a.b import c``)."""
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            roots.add("." if node.level else node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("tool", TOOLS)
def test_a_tool_imports_only_the_standard_library_and_mpmath(tool):
    roots = _imported_roots(BENCHMARKS / f"{tool}.py")
    assert roots - set(sys.stdlib_module_names) - {"__future__"} <= {"mpmath"}, roots


def _scripts() -> list[Path]:
    return sorted(p for folder in ("benchmarks", "examples") for p in (ROOT / folder).rglob("*.py"))


@pytest.mark.parametrize("path", _scripts(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_script_puts_benchmarks_on_the_import_path_or_imports_a_tool_bare(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and ast.unparse(node.func) in ("sys.path.insert", "sys.path.append"):
            assert "benchmarks" not in ast.unparse(node), f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}"
        if isinstance(node, ast.Import):
            bare = {alias.name for alias in node.names} & set(TOOLS)
            assert not bare, f"{path.relative_to(ROOT)}:{node.lineno} imports {bare} as a top-level module"

