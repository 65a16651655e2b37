"""No docstring of hypgeo or hypliloc holds a control character: a backslash sequence of LaTeX in a non-raw string
(``"\\frac"``, ``"\\tanh"``, ``"\\boxplus"``) turns into form feed, tab or backspace and shows as a box in the API
reference."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = sorted([*(ROOT / "hypgeo").rglob("*.py"), *(ROOT / "examples" / "hypliloc" / "hypliloc").rglob("*.py")])
DOC_NODES = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)


def control_characters(path: Path) -> list[str]:
    """``"LINE: 'repr of the characters'"`` for each docstring of ``path`` with a character below U+0020 other than
    the newline."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, DOC_NODES):
            doc = ast.get_docstring(node, clean=False)
            bad = sorted({ch for ch in doc or "" if ord(ch) < 32 and ch != "\n"})
            if bad:
                found.append(f"{getattr(node, 'lineno', 1)}: {bad!r}")
    return found


def test_the_check_sees_an_escaped_latex_command(tmp_path):
    src = tmp_path / "m.py"
    src.write_text('def f():\n    """x \\frac{a}{b}"""\n')
    assert control_characters(src) == ["1: ['\\x0c']"]
    src.write_text('def f():\n    r"""x \\frac{a}{b}"""\n')
    assert control_characters(src) == []


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(ROOT)) for p in SOURCES])
def test_no_control_character_in_a_docstring(path):
    assert control_characters(path) == []
