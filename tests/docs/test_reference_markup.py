r"""The API reference reads the docstrings' reStructuredText (docs/extensions/rst_docstrings.py): every formula of
hypgeo and hypliloc converts to MathML, every docstring converts to Markdown with no role or directive left, and the
built reference page holds no raw markup, its cross references link where the target has an entry and are code
where it has none, and it loads nothing from outside the site."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = sorted([*(ROOT / "hypgeo").rglob("*.py"), *(ROOT / "examples" / "hypliloc" / "hypliloc").rglob("*.py")])
DOC_NODES = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
#: reStructuredText a Markdown renderer would show as typed (a role reaches the HTML as ":func:<code>x</code>")
RAW_MARKUP = re.compile(r":math:|\.\. math::|:(?:func|class|mod|meth|attr|data|exc|obj):|:[a-z]+:(?:<code>|`)")
MATHML = "http://www.w3.org/1998/Math/MathML"


def docstrings(path: Path) -> list[tuple[int, str]]:
    return [
        (getattr(node, "lineno", 1), ast.get_docstring(node))
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path)))
        if isinstance(node, DOC_NODES) and ast.get_docstring(node)
    ]


def test_formulas_are_found_in_roles_and_in_every_group_of_a_math_block(rst_docstrings):
    doc = "A :math:`x^2` and :math:`\\frac{a}\n{b}`:\n\n.. math:: a = b\n    + c\n\n    d = e\n\nafter :math:`y`."
    assert rst_docstrings.formulas(doc) == ["x^2", "\\frac{a}\n{b}", "y", "a = b\n+ c", "d = e"]


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(ROOT)) for p in SOURCES])
def test_every_formula_converts(rst_docstrings, path):
    failures = []
    for line, doc in docstrings(path):
        found = rst_docstrings.formulas(doc)
        assert len(found) >= doc.count(":math:`") + doc.count(".. math::"), f"line {line}: a formula was missed"
        for tex in found:
            for display in (False, True):
                try:
                    rst_docstrings.latex_to_mathml(tex, display=display)
                except ValueError as error:
                    failures.append(f"line {line}: {error}")
    assert failures == []


@pytest.mark.parametrize(
    ("tex", "expected"),
    [
        ("\\mathbb{D}", "<mi>\U0001d53b</mi>"),  # braced: latex2mathml writes the character
        ("\\mathbb E", "<mi>\U0001d53c</mi>"),  # unbraced: mathvariant, which MathML Core ignores
        ("\\mathcal N", "<mi>\U0001d4a9</mi>"),
        ("\\mathcal B", "<mi>\u212c</mi>"),  # a hole of the Mathematical Alphanumeric Symbols
        ("\\mathbf 1", "<mn>\U0001d7cf</mn>"),
        ("a\\!b", '<mspace width="-0.1667em">'),
        ("\\Big)^{2}", '<msup><mrow><mo minsize="1.623em" maxsize="1.623em">&#x29;</mo></mrow>'),  # it stretches
        ("\\text{a_b *c*}", "<mtext>a&#x5F;b&#xA0;&#x2A;c&#x2A;</mtext>"),  # Markdown sees no emphasis
    ],
)
def test_mathml_is_what_browsers_lay_out(rst_docstrings, tex, expected):
    assert expected in rst_docstrings.latex_to_mathml(tex)


@pytest.mark.parametrize("tex", ["\\notacommand x", "x_{", "\\big\\| x \\big\\|"])
def test_a_formula_that_does_not_convert_is_named(rst_docstrings, tex):
    with pytest.raises(ValueError, match=re.escape(repr(tex))):
        rst_docstrings.latex_to_mathml(tex)


@pytest.fixture(scope="module")
def converted(rst_docstrings):
    """``{path: docstring}`` of every object of hypgeo and hypliloc as the site reads it."""
    import griffe

    extensions = griffe.load_extensions(str(rst_docstrings.__file__))
    found = {}
    for package, search in (("hypgeo", ROOT), ("hypliloc", ROOT / "examples" / "hypliloc")):
        pending = [griffe.load(package, search_paths=[str(search)], allow_inspection=False, extensions=extensions)]
        while pending:
            obj = pending.pop()
            if obj.docstring is not None:
                found[obj.path] = obj.docstring.value
            pending.extend(member for member in obj.members.values() if not member.is_alias)
    return found


def test_no_docstring_keeps_a_role_or_a_directive(converted):
    assert len(converted) > 500
    left = {path: RAW_MARKUP.findall(doc) for path, doc in converted.items() if RAW_MARKUP.search(doc)}
    assert left == {}


PACKAGE = {
    "pkg/__init__.py": '"""The package."""\nfrom pkg.core import thing\n',
    "pkg/core.py": (
        '"""Core: :func:`thing`, :func:`~pkg.core.thing`, :func:`the thing <thing>`, :func:`!thing`, :mod:`pkg`,\n'
        ":class:`pkg.thing`, :func:`_private`, :class:`Unknown`, :class:`pkg.core.Missing`.\n\n"
        'Example::\n\n    thing()\n"""\n'
        "def thing():\n    \"\"\"Uses :func:`_private` and :meth:`Box.open`.\"\"\"\n"
        "def _private():\n    pass\n"
        "class Box:\n    def open(self):\n        pass\n"
    ),
}


def test_a_cross_reference_is_an_optional_autoref_to_the_name_the_scope_resolves(rst_docstrings, tmp_path):
    import griffe

    for name, text in PACKAGE.items():
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text(text)
    extensions = griffe.load_extensions(str(rst_docstrings.__file__))
    pkg = griffe.load("pkg", search_paths=[str(tmp_path)], allow_inspection=False, extensions=extensions)

    def ref(identifier, title):
        return f'<autoref optional identifier="{identifier}">`{title}`</autoref>'

    assert pkg["core"].docstring.value == (
        f"Core: {ref('pkg.core.thing', 'thing')}, {ref('pkg.core.thing', 'thing')}, "
        f"{ref('pkg.core.thing', 'the thing')}, `thing`, {ref('pkg', 'pkg')},\n"
        f"{ref('pkg.core.thing', 'pkg.thing')}, `_private`, `Unknown`, `pkg.core.Missing`.\n\n"
        "Example:\n\n    thing()"
    )
    assert pkg["core.thing"].docstring.value == f"Uses `_private` and {ref('pkg.core.Box.open', 'Box.open')}."


def test_the_reference_page_renders(site):
    page = (site / "reference" / "index.html").read_text()
    assert RAW_MARKUP.findall(page) == []
    assert page.count("<math") > 150 and '<math display="block">' in page
    # autorefs resolved every cross reference: a link to an entry of the page, or code (an unresolved
    # non-optional one would stay as "[<code>title</code>][identifier]")
    assert "<autoref" not in page and "</code>][" not in page
    anchors = set(re.findall(r'\bid="([^"]+)"', page))
    linked = re.findall(r'<a class="autorefs autorefs-internal"[^>]*href="#([^"]+)"><code>', page)
    assert len(linked) > 20 and set(linked) <= anchors
    assert [target for target in linked if "._" in target] == []


def test_the_reference_page_loads_nothing_from_outside_the_site(site):
    page = (site / "reference" / "index.html").read_text()
    sources = re.findall(r'<(?:script|link|img)\b[^>]*\b(?:src|href)="([^"]*)"', page)
    assert sources and [source for source in sources if re.match(r"(?:[a-z]+:)?//", source)] == []
