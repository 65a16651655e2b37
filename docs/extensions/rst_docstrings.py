r"""The docstrings' reStructuredText, read by the site: a griffe extension (mkdocs.yml, the python handler's
``extensions``) that rewrites every docstring of a loaded package into the Markdown that mkdocstrings renders,
before its Google sections are parsed.

- ``:math:`...``` and ``.. math::`` blocks become MathML (latex2mathml), which browsers lay out natively: the site
  needs no script and no CDN for its formulas. A ``.. math::`` body holds one equation per blank-line-separated
  group, as in Sphinx.
- ``:func:``, ``:meth:``, ``:class:``, ``:attr:``, ``:mod:``, ``:data:``, ``:exc:``, ``:obj:`` (with Sphinx's
  ``~name``, ``!name`` and ``title <name>`` forms) become an optional autorefs cross reference to the name the
  object's scope resolves it to: a link to the entry where the reference renders one, the name as code where it
  does not (another package, a member the page leaves out); a private target (a ``_`` part) or a name the scope
  cannot resolve is code directly.
- A paragraph ending in ``::`` (a literal block follows) ends in ``:``; the indented block under it already is
  Markdown's code block, as ``double-backtick`` literals already are its code spans.
"""

from __future__ import annotations

import html
import re
import unicodedata
import xml.etree.ElementTree as ET
from typing import Any

from griffe import Extension, NameResolutionError, Object
from latex2mathml.converter import convert

#: Sphinx's Python-domain roles, each rendered as a cross reference
ROLE = re.compile(r":(?:py:)?(?:func|meth|class|attr|mod|data|exc|obj):`(?P<body>[^`]+)`")
INLINE_MATH = re.compile(r":math:`(?P<tex>[^`]+)`")
MATH_DIRECTIVE = re.compile(r"^(?P<indent>[ \t]*)\.\. math::[ \t]*(?P<first>.*)$")
LITERAL_MARKER = re.compile(r"(?<=\S)::$", re.MULTILINE)
#: MathML 3 named spaces (latex2mathml writes ``\!`` as one); MathML Core, what browsers implement, has none
NAMED_SPACES = {
    f"{sign}{name}mathspace": f"{'-' if sign else ''}{em / 18:.4f}em"
    for sign in ("", "negative")
    for em, name in enumerate(("veryverythin", "verythin", "thin", "medium", "thick", "verythick", "veryverythick"), 1)
}
#: the elements that set scripts on their first child, the base
SCRIPTS = {"msub", "msup", "msubsup", "munder", "mover", "munderover"}
#: mathvariant values and their names in the Unicode Mathematical Alphanumeric Symbols
VARIANT_NAMES = {
    "bold": "BOLD",
    "italic": "ITALIC",
    "bold-italic": "BOLD ITALIC",
    "double-struck": "DOUBLE-STRUCK",
    "script": "SCRIPT",
    "bold-script": "BOLD SCRIPT",
    "fraktur": "FRAKTUR",
    "bold-fraktur": "BOLD FRAKTUR",
    "sans-serif": "SANS-SERIF",
    "monospace": "MONOSPACE",
}


def _variant_character(char: str, variant: str, tex: str) -> str:
    """``char`` in ``variant`` as one Unicode character (MathML Core honours no mathvariant but ``normal``): the
    Mathematical Alphanumeric Symbols, or the Letterlike Symbols that fill their holes (double-struck C is U+2102,
    script B is U+212C)."""
    base = unicodedata.name(char).replace("LATIN ", "").replace("GREEK ", "").replace(" LETTER", "")
    variant_name = VARIANT_NAMES.get(variant)
    if variant_name is None:
        raise ValueError(f"formula {tex!r}: mathvariant {variant!r} has no Unicode form")
    for name in (f"MATHEMATICAL {variant_name} {base}", f"{variant_name} {base}"):
        try:
            return unicodedata.lookup(name)
        except KeyError:
            continue
    raise ValueError(f"formula {tex!r}: no {variant} form of {char!r} in Unicode")


def _local(element: ET.Element | None) -> str | None:
    """The tag of ``element`` without its namespace."""
    return None if element is None else element.tag.rpartition("}")[2]


def _serialise(element: ET.Element) -> str:
    """``element`` as HTML with every text character but letters, digits and spaces written as a character
    reference, so that Markdown (emphasis, escapes) cannot alter it; tags without the MathML namespace, which the
    HTML parser supplies."""
    def text(value: str | None) -> str:
        return "".join(ch if ch.isalnum() or ch == " " else f"&#x{ord(ch):X};" for ch in value or "")

    tag = _local(element)
    attrs = "".join(f' {key}="{html.escape(value)}"' for key, value in element.attrib.items())
    inner = text(element.text) + "".join(_serialise(child) + text(child.tail) for child in element)
    return f"<{tag}{attrs}>{inner}</{tag}>"


def latex_to_mathml(tex: str, *, display: bool = False) -> str:
    """The MathML of one formula, as browsers implementing MathML Core lay it out.

    Raises:
        ValueError: the formula does not convert, or leaves a command latex2mathml does not know as text.
    """
    try:
        root = ET.fromstring(convert(tex, display="block" if display else "inline"))
    except Exception as error:  # latex2mathml raises its own exception classes, one per syntax error
        raise ValueError(f"formula {tex!r} does not convert: {type(error).__name__} {error}") from error
    for element in root.iter():
        if "\\" in (element.text or ""):
            raise ValueError(f"formula {tex!r}: {element.text!r} is left as text (a command latex2mathml lacks)")
        variant = element.attrib.get("mathvariant", "normal")
        if variant != "normal" and element.text and len(element.text) == 1:
            element.text = _variant_character(element.text, variant, tex)
            del element.attrib["mathvariant"]
        width = element.attrib.get("width")
        if width in NAMED_SPACES:
            element.attrib["width"] = NAMED_SPACES[width]
        # a sized fence carrying a script (\Big)^{n}): Chromium stretches it only as the one child of a row
        base = element[0] if len(element) else None
        if _local(element) in SCRIPTS and _local(base) == "mo" and "minsize" in base.attrib:
            element[0] = ET.Element(element.tag.replace(_local(element), "mrow"))
            element[0].append(base)
    return _serialise(root)


def math_blocks(text: str) -> list[tuple[int, int, str]]:
    """``(first line, end line, body)`` of each ``.. math::`` directive in ``text``: the body is the directive's
    own line and every following line that is blank or indented deeper, dedented and stripped."""
    lines = text.split("\n")
    blocks = []
    index = 0
    while index < len(lines):
        match = MATH_DIRECTIVE.match(lines[index])
        if match is None:
            index += 1
            continue
        indent = len(match["indent"])
        end = index + 1
        while end < len(lines) and (not lines[end].strip() or len(lines[end]) - len(lines[end].lstrip()) > indent):
            end += 1
        body = [match["first"], *(line.strip() for line in lines[index + 1 : end])]
        blocks.append((index, end, "\n".join(body).strip()))
        index = end
    return blocks


def equations(body: str) -> list[str]:
    """The equations of one ``.. math::`` body: its blank-line-separated groups."""
    return [group.strip() for group in re.split(r"\n\s*\n", body) if group.strip()]


def formulas(text: str) -> list[str]:
    """Every formula of a docstring: the ``:math:`` roles and the equations of the ``.. math::`` blocks."""
    found = [match["tex"] for match in INLINE_MATH.finditer(text)]
    for _, _, body in math_blocks(text):
        found.extend(equations(body))
    return found


def _display_math(text: str) -> str:
    lines = text.split("\n")
    for start, end, body in reversed(math_blocks(text)):
        indent = MATH_DIRECTIVE.match(lines[start])["indent"]
        block = [""]
        for equation in equations(body):
            block += [indent + latex_to_mathml(equation, display=True), ""]
        lines[start:end] = block
    return "\n".join(lines)


def resolve(target: str, scope: Object) -> str | None:
    """The full path of the object ``target`` names in the docstring of ``scope``: its first part resolved in the
    scope (members, imports, enclosing objects), or the whole an absolute path in the loaded packages; None when
    neither finds it."""
    first, dot, rest = target.partition(".")
    try:
        return scope.resolve(first) + dot + rest
    except NameResolutionError:
        pass
    try:
        found = scope.modules_collection[target]
    except KeyError:
        return None
    return found.target_path if found.is_alias else found.path


def cross_reference(body: str, scope: Object) -> str:
    """The Markdown of one role's body (``name``, ``~name``, ``!name`` or ``title <name>``) written in the
    docstring of ``scope``."""
    title = None
    if body.endswith(">") and " <" in body:
        title, _, body = body[:-1].rpartition(" <")
    linked = not body.startswith("!")
    target = body.lstrip("!~.")
    if title is None:
        title = target.rpartition(".")[2] if body.lstrip("!").startswith("~") else target
    code = f"`{title}`"
    identifier = resolve(target, scope)
    if identifier is None or not linked or any(part.startswith("_") for part in identifier.split(".")):
        return code
    return f'<autoref optional identifier="{html.escape(identifier)}">{code}</autoref>'


def markdown(docstring: str, scope: Object) -> str:
    """``docstring`` (reStructuredText roles and directives in Google sections) as the Markdown mkdocstrings renders,
    its names resolved in the scope of ``scope``."""
    text = _display_math(docstring)
    # in a span: a line that starts with <math> would be a raw HTML block to Markdown, ending the paragraph
    text = INLINE_MATH.sub(lambda match: f"<span>{latex_to_mathml(match['tex'])}</span>", text)
    text = ROLE.sub(lambda match: cross_reference(match["body"], scope), text)
    return LITERAL_MARKER.sub(":", text)


class RestructuredTextDocstrings(Extension):
    """Rewrites each docstring of a package once it is loaded (aliases share their target's docstring)."""

    def on_package(self, *, pkg: Object, **kwargs: Any) -> None:
        pending = [pkg]
        while pending:
            obj = pending.pop()
            if obj.docstring is not None:
                try:
                    obj.docstring.value = markdown(obj.docstring.value, obj)
                except ValueError as error:
                    raise ValueError(f"the docstring of {obj.path} (line {obj.docstring.lineno}): {error}") from error
            pending.extend(member for member in obj.members.values() if not member.is_alias)
