"""docs/architecture.md's import graph is the code's: every import of hypliloc (top-level and inside functions, and
by name through ``importlib.import_module``), one node per module, the subpackages data/, sim/ and model/ and the
library hypgeo as one node each; and the graph has no circle.

An ``importlib.import_module`` (or ``__import__``) call counts as an import of the module its argument names: a
string literal, or an f-string whose literal start names a module (``f"hypliloc.data.{name}"`` is an import of
data/). A name computed otherwise (``import_module(COMMANDS[command])``) counts as an import of every hypliloc
module that a string of the file names whole (``"hypliloc.train"``): what the file can import by name. A module's
``if __name__ == "__main__":`` block is its entry point, outside the graph as ``__main__.py`` is: it runs only when
the module is the program, and nothing imports it.

On a mismatch the message holds the block the document should carry."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "examples" / "hypliloc" / "hypliloc"
DOC = ROOT / "docs" / "architecture.md"
#: subpackages shown as one node
COLLAPSED = ("data", "sim", "model")
BEGIN, END = "<!-- import graph: begin -->", "<!-- import graph: end -->"


def _node(dotted: str) -> str | None:
    """The graph node of an imported module name (None outside hypliloc and hypgeo)."""
    parts = dotted.split(".")
    if parts[0] == "hypgeo":
        return "hypgeo"
    if parts[0] != "hypliloc" or len(parts) == 1:
        return None
    return parts[1] if parts[1] in COLLAPSED else parts[1]


#: a string that names a module whole
_MODULE_NAME = re.compile(r"(?:hypliloc|hypgeo)(?:\.[A-Za-z_]\w*)*")


def _is_main_block(stmt: ast.stmt) -> bool:
    """``if __name__ == "__main__":``"""
    test = stmt.test if isinstance(stmt, ast.If) else None
    return (isinstance(test, ast.Compare) and isinstance(test.left, ast.Name) and test.left.id == "__name__"
            and len(test.comparators) == 1 and isinstance(test.comparators[0], ast.Constant)
            and test.comparators[0].value == "__main__")


def _is_import_by_name(call: ast.Call) -> bool:
    """``importlib.import_module(...)``, ``import_module(...)`` or ``__import__(...)``."""
    f = call.func
    if isinstance(f, ast.Attribute):
        return f.attr == "import_module" and isinstance(f.value, ast.Name) and f.value.id == "importlib"
    return isinstance(f, ast.Name) and f.id in ("import_module", "__import__")


def _named_modules(tree: ast.AST) -> list[str]:
    """The module names that strings of ``tree`` hold whole (a docstring never does)."""
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and _MODULE_NAME.fullmatch(n.value)]


def _by_name(call: ast.Call, tree: ast.AST) -> list[str]:
    """The modules that ``call``, an import by name in the file ``tree``, may import."""
    arg = call.args[0] if call.args else None
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return [arg.value]
    if isinstance(arg, ast.JoinedStr) and arg.values and isinstance(arg.values[0], ast.Constant):
        prefix = arg.values[0].value.rsplit(".", 1)[0]  # f"hypliloc.data.{x}": hypliloc.data
        if _node(prefix) is not None:
            return [prefix]
    return _named_modules(tree)


def imported_names(source: str, package: str) -> list[str]:
    """Every module name that the module ``source`` of the package ``package`` imports: import statements (relative
    ones resolved) and imports by name (:func:`_by_name`), in the order of an AST walk; its ``__main__`` block left
    out."""
    tree = ast.parse(source)
    entry = {id(n) for stmt in tree.body if _is_main_block(stmt) for n in ast.walk(stmt)}
    found: list[str] = []
    for node in ast.walk(tree):
        if id(node) in entry:
            continue
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from .x import y inside a subpackage
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                found.append(f"{base}.{node.module}" if node.module else base)
            elif node.module == "hypliloc":  # from hypliloc import checkpoint, ...
                found += [f"hypliloc.{a.name}" for a in node.names]
            else:
                found.append(node.module or "")
        elif isinstance(node, ast.Call) and _is_import_by_name(node):
            found += _by_name(node, tree)
    return found


def import_graph(package_dir: Path = PACKAGE) -> dict[str, set[str]]:
    """``{node: nodes it imports}`` over every .py file of the hypliloc package at ``package_dir`` (self-imports
    left out)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(package_dir.rglob("*.py")):
        src = path.relative_to(package_dir).with_suffix("").parts[0]
        if src in ("__init__", "__main__"):
            continue
        deps = graph.setdefault(src, set())
        package = ".".join(("hypliloc", *path.relative_to(package_dir).parent.parts))
        for name in imported_names(path.read_text(), package):
            target = _node(name)
            if target is not None and target != src:
                deps.add(target)
    return graph


def graph_text(graph: dict[str, set[str]]) -> str:
    """One line per node, ``node -> dep, dep`` (sorted), as docs/architecture.md writes it."""
    return "\n".join(f"{n} -> {', '.join(sorted(d)) or '(nothing)'}" for n, d in sorted(graph.items()))


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def _tangles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The sets of two or more nodes that each reach one another (the strongly connected components), sorted."""
    def reach(n: str) -> set[str]:
        seen, todo = set(), [n]
        while todo:
            for d in graph.get(todo.pop(), ()):
                if d not in seen:
                    seen.add(d)
                    todo.append(d)
        return seen

    reached = {n: reach(n) for n in graph}
    parts = {frozenset({n, *(m for m in reached[n] if n in reached.get(m, ()))}) for n in graph}
    return sorted((set(p) for p in parts if len(p) > 1), key=sorted)


def test_the_import_graph_has_no_circle():
    graph = import_graph()
    assert _cycle(graph) is None, (f"import circle: {' -> '.join(_cycle(graph))}; modules that import one another: "
                                   f"{_tangles(graph)}")


def test_the_tangle_finder_finds_them():
    assert _tangles({"a": {"b"}, "b": {"a", "c"}, "c": {"d"}, "d": {"c"}, "e": {"a"}}) == [{"a", "b"}, {"c", "d"}]
    assert _tangles({"a": {"b"}, "b": set()}) == []


def test_the_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_imports_by_name_are_seen_and_the_entry_point_is_not():
    source = (
        "import importlib\n"
        "from importlib import import_module\n"
        "def a():\n    return importlib.import_module('hypliloc.train')\n"
        "def b(name):\n    return import_module(f'hypliloc.data.{name}')\n"
        "def c():\n    return __import__('hypliloc.plots')\n"
        "if __name__ == '__main__':\n    from hypliloc.cli import main\n"
    )
    assert sorted(imported_names(source, "hypliloc")) == ["hypliloc.data", "hypliloc.plots", "hypliloc.train",
                                                          "importlib", "importlib"]
    computed = ("import importlib\n"
                "COMMANDS = {'train': ('hypliloc.train', 'train a model'), 'show': ('hypliloc.show', 'draw')}\n"
                "def run(command):\n    \"\"\"hypliloc.evaluate, named in a docstring only.\"\"\"\n"
                "    return importlib.import_module(COMMANDS[command][0])\n")
    assert sorted(imported_names(computed, "hypliloc")) == ["hypliloc.show", "hypliloc.train", "importlib"]
    loose = "import importlib\nimportlib.import_module(f'hypliloc.{x}')\nN = 'hypliloc.loss'\n"
    assert sorted(imported_names(loose, "hypliloc")) == ["hypliloc.loss", "importlib"]  # no module in its start


def test_a_circle_made_by_an_import_by_name_is_found(tmp_path):
    """The dispatcher imports the command by name and the command imports the dispatcher: a circle; the same import
    in the command's ``__main__`` block is none."""
    package = tmp_path / "hypliloc"
    package.mkdir()
    (package / "cli.py").write_text("import importlib\nCOMMANDS = {'train': 'hypliloc.train'}\n"
                                    "def main(c):\n    importlib.import_module(COMMANDS[c]).run()\n")
    (package / "train.py").write_text("def main():\n    from hypliloc.cli import main\n")
    graph = import_graph(package)
    assert graph == {"cli": {"train"}, "train": {"cli"}} and _cycle(graph) == ["cli", "train", "cli"]
    (package / "train.py").write_text("import sys\nif __name__ == '__main__':\n    from hypliloc.cli import main\n")
    assert _cycle(import_graph(package)) is None


def test_architecture_md_carries_the_code_graph():
    text = DOC.read_text()
    assert BEGIN in text and END in text, f"{DOC} lacks the {BEGIN} ... {END} block"
    block = text.split(BEGIN, 1)[1].split(END, 1)[0].strip().strip("`").strip()
    want = graph_text(import_graph())
    assert block == want, f"docs/architecture.md's import graph is stale; it should read:\n```\n{want}\n```"
