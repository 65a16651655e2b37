"""hypgeo._limits is the one home of hypgeo's eps constants and dtype limits (issue 29, item 3).

The modules of hypgeo (``hypgeo/*.py``, ``hypgeo/nn/*.py``) are parsed with :mod:`ast`; outside ``_limits.py``:

* no module-level (or class-level) constant is assigned from a numeric literal expression whose value, or one of
  whose literals, is below ``1e-6`` in magnitude (a floor or an eps), nor from an expression that reads
  ``torch.finfo``;
* no code reads ``torch.finfo`` at all (the dtype limits are :func:`hypgeo._limits.machine_eps`,
  :func:`hypgeo._limits.largest` and :func:`hypgeo._limits.smallest_normal`);
* no function holds a numeric literal below ``1e-6`` other than those of :data:`ALLOWED_SMALL_LITERALS`.
"""

from __future__ import annotations

import ast
import math
import operator
from pathlib import Path

import pytest
import torch

import hypgeo
from hypgeo import _limits

PACKAGE = Path(hypgeo.__file__).resolve().parent
MODULES = sorted(PACKAGE.glob("*.py")) + sorted((PACKAGE / "nn").glob("*.py"))
SMALL = 1e-6

#: Literals below SMALL kept inside functions outside _limits.py, by (module, value): each is an algorithmic
#: parameter, not a numerical limit.
ALLOWED_SMALL_LITERALS = {
    # the first point of the 1.05-geometric grid on which the Riemannian normal's normaliser places its switch
    # from the power series to the closed form: where the search starts, not a floor of any quantity
    ("distributions.py", 1e-8),
}

#: Module-level constants kept outside _limits.py that the checks would flag, by (module, name): each is maths,
#: not a numerical limit.
ALLOWED_CONSTANTS = {
    # the Taylor coefficients of log(sinh(y)/y) and y coth(y) (exact rationals of Bernoulli numbers, k = 1..10):
    # their higher terms are small numbers, not floors
    ("distributions.py", "_LOG_SINHC_SERIES"),
    ("distributions.py", "_YCOTH_SERIES"),
}

_BINOPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}


def _literal_value(node: ast.AST) -> float | None:
    """The value of a numeric literal expression (numbers, + - * / **, unary minus), else None."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _literal_value(node.operand)
        return None if v is None else (-v if isinstance(node.op, ast.USub) else v)
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        a, b = _literal_value(node.left), _literal_value(node.right)
        if a is None or b is None:
            return None
        try:
            return float(_BINOPS[type(node.op)](a, b))
        except (ArithmeticError, ValueError):
            return None
    return None


def _is_small(v: float | None) -> bool:
    return v is not None and math.isfinite(v) and 0.0 < abs(v) < SMALL


def _small_literals(node: ast.AST) -> list[float]:
    """Numeric literal expressions below SMALL under ``node``: whole literal expressions and their literals."""
    found = []
    for sub in ast.walk(node):
        v = _literal_value(sub)
        if _is_small(v):
            found.append(v)
    return found


def _reads_finfo(node: ast.AST) -> bool:
    return any(
        (isinstance(sub, ast.Attribute) and sub.attr == "finfo") or (isinstance(sub, ast.Name) and sub.id == "finfo")
        for sub in ast.walk(node)
    )


def _assignments(body: list[ast.stmt]):
    """``(name, value)`` of the assignments of a module or class body (classes' bodies too)."""
    for stmt in body:
        if isinstance(stmt, ast.Assign) and stmt.value is not None:
            for target in stmt.targets:
                if isinstance(target, ast.Name):
                    yield target.id, stmt.value
        elif isinstance(stmt, ast.AnnAssign) and stmt.value is not None and isinstance(stmt.target, ast.Name):
            yield stmt.target.id, stmt.value
        elif isinstance(stmt, ast.ClassDef):
            yield from _assignments(stmt.body)


def constant_violations(source: str, module: str) -> list[str]:
    """Module- and class-level constants of ``source`` that are eps constants or dtype limits."""
    out = []
    for name, value in _assignments(ast.parse(source).body):
        if (module, name) in ALLOWED_CONSTANTS:
            continue
        if _small_literals(value):
            out.append(f"{module}: {name} = {ast.unparse(value)} (a literal below {SMALL})")
        elif _reads_finfo(value):
            out.append(f"{module}: {name} = {ast.unparse(value)} (reads torch.finfo)")
    return out


def inline_violations(source: str, module: str) -> list[str]:
    """Reads of ``torch.finfo`` anywhere, and literals below SMALL inside functions, not allowed."""
    tree = ast.parse(source)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "finfo":
            out.append(f"{module}:{node.lineno}: {ast.unparse(node)} (a dtype limit read outside _limits)")
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            for v in _small_literals(node):
                if (module, v) not in ALLOWED_SMALL_LITERALS:
                    out.append(f"{module}:{node.lineno}: literal {v!r} in {getattr(node, 'name', 'lambda')}")
    return sorted(set(out))


def _modules_outside_limits():
    for path in MODULES:
        if path.name == "_limits.py" and path.parent == PACKAGE:
            continue
        yield str(path.relative_to(PACKAGE)), path.read_text()


def test_modules_are_found():
    names = {str(p.relative_to(PACKAGE)) for p in MODULES}
    assert {"_limits.py", "_norms.py", "_boundary.py", "poincare.py", "nn/attention.py"} <= names


def test_no_eps_constant_outside_limits():
    bad = [v for module, source in _modules_outside_limits() for v in constant_violations(source, module)]
    assert not bad, "eps constants / dtype limits outside hypgeo/_limits.py:\n" + "\n".join(bad)


def test_no_inline_finfo_or_small_literal_outside_limits():
    bad = [v for module, source in _modules_outside_limits() for v in inline_violations(source, module)]
    assert not bad, "dtype limits or small literals outside hypgeo/_limits.py:\n" + "\n".join(bad)


def test_allow_lists_name_what_exists():
    """Every allowed literal still occurs in its module (a stale entry would hide a new one of the same value)."""
    sources = dict(_modules_outside_limits())
    for module, value in ALLOWED_SMALL_LITERALS:
        tree = ast.parse(sources[module])
        funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))]
        assert any(value in _small_literals(f) for f in funcs), (module, value)
    for module, name in ALLOWED_CONSTANTS:
        assert name in dict(_assignments(ast.parse(sources[module]).body)), (module, name)


@pytest.mark.parametrize(
    "source",
    [
        "import torch\n_TINY64 = float(torch.finfo(torch.float64).tiny)\n",
        "_SMALL64 = 2.0**-510\n",
        "EPS: float = 1e-15\n",
        "_FLOOR = -1e-300\n",
        "import torch\n_S = {dt: 1.0 - 2.0 * float(torch.finfo(dt).eps) for dt in (torch.float32,)}\n",
        "class A:\n    floor = 1e-12\n",
    ],
)
def test_the_constant_check_flags(source):
    assert constant_violations(source, "x.py")


@pytest.mark.parametrize(
    "source",
    [
        "import torch\ndef f(x):\n    return x.clamp_min(torch.finfo(x.dtype).tiny)\n",
        "def f(x):\n    return x.clamp_min(1e-15)\n",
        "f = lambda x: max(x, 2.0**-40)\n",
    ],
)
def test_the_inline_check_flags(source):
    assert inline_violations(source, "x.py")


@pytest.mark.parametrize("source", ["_CHUNK = 1 << 15\n", "_CUT = 0.5\n", "_BIG = 1e4\n", "X = 1e-6\n"])
def test_the_constant_check_passes_plain_parameters(source):
    assert not constant_violations(source, "x.py")


def test_moved_values():
    """The constants that moved into _limits keep their values bit for bit."""
    assert _limits.TINY64 == float(torch.finfo(torch.float64).tiny) == 2.0**-1022
    assert _limits.SMALL_NORM64 == 2.0**-510 and (_limits.SMALL_NORM64**2) >= _limits.TINY64
    f64 = float(torch.finfo(torch.float64).eps)
    for dt in (torch.float16, torch.bfloat16, torch.float32, torch.float64):
        assert _limits.ONE_PASS_SHRINK[dt] == 1.0 - 2.0 * float(torch.finfo(dt).eps) - 16.0 * f64
        assert _limits.machine_eps(dt) == torch.finfo(dt).eps == _limits.boundary_margin(dt)
        assert _limits.largest(dt) == torch.finfo(dt).max == -torch.finfo(dt).min
        assert _limits.smallest_normal(dt) == torch.finfo(dt).tiny
    assert _limits.NORM64_ROUNDING == 4 * f64
