"""examples/wordnet tests: the example and the fixture writer on the path, the fixture database."""

import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2] / "examples" / "wordnet"))
sys.path.insert(0, str(HERE))

from wordnet_fixture import write_database  # noqa: E402


@pytest.fixture(scope="session")
def wordnet_dir(tmp_path_factory) -> Path:
    """A small database in the WordNet 3.0 format (wordnet_fixture.SYNSETS)."""
    return write_database(tmp_path_factory.mktemp("wordnet") / "dict")
