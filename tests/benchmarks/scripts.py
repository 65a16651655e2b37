"""Importing a script of benchmarks/ or a study of examples/hypliloc/studies/ as a module and reading its markdown
tables, for the tests of tests/benchmarks (a helper, not a test module)."""

import importlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = ROOT / "benchmarks"
STUDIES = ROOT / "examples" / "hypliloc" / "studies"


def load_benchmark(stem: str):
    """The module ``benchmarks.<stem>``, imported as ``python -m benchmarks.<stem>`` runs it (the repository root,
    the directory pytest runs from, on the import path)."""
    return importlib.import_module(f"benchmarks.{stem}")


def load_study(stem: str):
    """The module ``examples.hypliloc.studies.<stem>``, imported as ``python -m examples.hypliloc.studies.<stem>``
    runs it from the repository root."""
    return importlib.import_module(f"examples.hypliloc.studies.{stem}")


def markdown_table(report: str, header: str) -> list[list[str]]:
    """Body rows (as cells) of the markdown table in the section of ``report`` that starts with ``header``."""
    section = report.split(header, 1)[1].split("\n## ", 1)[0]
    lines = [line for line in section.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]
