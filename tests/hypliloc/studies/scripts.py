"""Importing a study of examples/hypliloc/studies/ as a module, for the tests of tests/hypliloc/studies (a helper,
not a test module). The markdown-table reader that the tests of both script folders use is
``tests.benchmarks.scripts.markdown_table``."""

import importlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
STUDIES = ROOT / "examples" / "hypliloc" / "studies"


def load_study(stem: str):
    """The module ``examples.hypliloc.studies.<stem>``, imported as ``python -m examples.hypliloc.studies.<stem>``
    runs it from the repository root (the directory pytest runs from, on the import path)."""
    return importlib.import_module(f"examples.hypliloc.studies.{stem}")
