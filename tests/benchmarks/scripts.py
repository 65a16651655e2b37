"""Importing a script of benchmarks/ as a module and reading the markdown tables of a report, for the tests of
tests/benchmarks (a helper, not a test module; the tests of HypLiLoc's studies, tests/hypliloc/studies, load theirs
with ``tests.hypliloc.studies.scripts.load_study`` and read tables with :func:`markdown_table` from here)."""

import importlib
from pathlib import Path

# tests/docs/test_results_ablation.py and test_results_significance.py import the studies' loader from here
from tests.hypliloc.studies.scripts import load_study  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = ROOT / "benchmarks"


def load_benchmark(stem: str):
    """The module ``benchmarks.<stem>``, imported as ``python -m benchmarks.<stem>`` runs it (the repository root,
    the directory pytest runs from, on the import path)."""
    return importlib.import_module(f"benchmarks.{stem}")


def markdown_table(report: str, header: str) -> list[list[str]]:
    """Body rows (as cells) of the markdown table in the section of ``report`` that starts with ``header``."""
    section = report.split(header, 1)[1].split("\n## ", 1)[0]
    lines = [line for line in section.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]
