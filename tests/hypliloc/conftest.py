"""Fixtures of the hypliloc tests: writers of tiny dataset files in the real layouts (the ``write`` fixture; the
preprocessed cache ``tiny_cache`` is in tests/conftest.py, for tests/hypliloc/studies too)."""

from types import SimpleNamespace

import pytest

from tests.hypliloc.writers import ins_csv, oxford_run, planar_bin, raw_png, scan_cloud, timestamps


@pytest.fixture(scope="session")
def write():
    return SimpleNamespace(
        planar_bin=planar_bin, ins_csv=ins_csv, timestamps=timestamps, raw_png=raw_png, oxford_run=oxford_run,
        scan_cloud=scan_cloud,
    )
