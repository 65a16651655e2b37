"""hypgeo's benchmarks import hypgeo through its public API only: every ``benchmarks/*.py``, parsed with ``ast``
(imports inside functions included), imports no ``hypgeo._*`` module (``import hypgeo._x``, ``from hypgeo._x
import ...``, ``from hypgeo import _x``, ``importlib.import_module("hypgeo._x")``) and no name starting with ``_``
from a public one (``from hypgeo.poincare import _f``). Also the public measurements that replaced private ones."""

import ast
from pathlib import Path

import pytest
import torch

from hypgeo import poincare as P
from tests.benchmarks.scripts import BENCHMARKS, load_benchmark

#: Scripts that still import a private name, each with the imports it makes and why. Strict: a script listed here
#: must make exactly these imports, so the entry fails (and is removed) once the script stops.
PENDING: dict[str, set[str]] = {}


def _private(dotted: str) -> bool:
    return any(part.startswith("_") for part in dotted.split("."))


def private_imports(path: Path) -> set[str]:
    """Each import of ``path`` that reaches a private part of hypgeo, as a line of source."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "hypgeo" and _private(alias.name):
                    found.add(f"import {alias.name}")
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module.split(".")[0] == "hypgeo":
            for alias in node.names:
                if _private(node.module) or alias.name.startswith("_"):
                    found.add(f"from {node.module} import {alias.name}")
        elif (isinstance(node, ast.Call) and ast.unparse(node.func).endswith("import_module") and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and node.args[0].value.split(".")[0] == "hypgeo" and _private(node.args[0].value)):
            found.add(f"import_module({node.args[0].value!r})")
    return found


SCRIPTS = sorted(BENCHMARKS.glob("*.py"))


def test_the_scan_sees_every_form_of_private_import(tmp_path):
    src = tmp_path / "probe.py"
    src.write_text("import hypgeo\nimport hypgeo._limits as L\nfrom hypgeo import poincare, _rowwise\n"
                   "from hypgeo.distributions import RiemannianNormal, _radial_plan\nimport importlib\n"
                   "def f():\n    from hypgeo._norms import norm64\n    return importlib.import_module('hypgeo._boundary')\n")
    assert private_imports(src) == {
        "import hypgeo._limits", "from hypgeo import _rowwise", "from hypgeo.distributions import _radial_plan",
        "from hypgeo._norms import norm64", "import_module('hypgeo._boundary')",
    }


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.name)
def test_a_benchmark_imports_only_public_hypgeo(path):
    assert private_imports(path) == PENDING.get(path.stem, set())


def test_every_pending_entry_names_a_script():
    assert set(PENDING) <= {p.stem for p in SCRIPTS}


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16, torch.float32])
def test_mixed_precisions_boundary_radius_is_hypgeos_boundary(dtype):
    """``mixed_precision.boundary_radius`` (the formula ``ln((2 - eps)/eps)``) against the library itself: the
    distance from the origin of a point ``poincare.project`` puts on the boundary, measured in float64."""
    on_boundary = P.project(torch.tensor([2.0], dtype=dtype))
    measured = float(P.dist0(on_boundary.double()))
    assert load_benchmark("mixed_precision").boundary_radius(dtype) == pytest.approx(measured, rel=1e-14)
