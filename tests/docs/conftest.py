"""What the tests of the documentation site share: the docs tools (the ``docs`` extra, ``make docs`` installs it)
and the site built once per session.

Without a tool a test skips on a developer's machine, saying what installs it, and fails under CI (``CI`` set),
where .ci/run installs everything."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXTENSION = ROOT / "docs" / "extensions" / "rst_docstrings.py"


def missing(what: str, install: str) -> None:
    """Skip (fail under CI) because ``what`` is not installed; ``install`` says how to get it."""
    message = f"{what} is not installed ({install})"
    if os.environ.get("CI"):
        pytest.fail(message)
    pytest.skip(message)


def require_docs_extra() -> None:
    for module in ("mkdocs", "mkdocstrings_handlers.python", "griffe", "latex2mathml"):
        if importlib.util.find_spec(module.partition(".")[0]) is None:
            missing(f"the docs extra's {module}", "make docs, or pip install -e '.[docs]'")


@pytest.fixture(scope="session")
def rst_docstrings():
    """docs/extensions/rst_docstrings.py, the griffe extension mkdocs.yml names (a file, not a package)."""
    require_docs_extra()
    spec = importlib.util.spec_from_file_location("rst_docstrings", EXTENSION)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Path:
    """The site as ``make docs`` builds it (``mkdocs build --strict``), into a temporary directory."""
    require_docs_extra()
    out = tmp_path_factory.mktemp("site")
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, run.stderr[-4000:]
    return out


@pytest.fixture(scope="session")
def chromium() -> str:
    """A headless Chromium: Debian's chromium-headless-shell, or chromium."""
    for name in ("chromium-headless-shell", "chromium"):
        if found := shutil.which(name):
            return found
    missing("a headless Chromium", "apt-get install chromium-headless-shell")
