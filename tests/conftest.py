"""Shared test settings (hypothesis profiles sized for a 2-core CI machine, one intra-op thread per worker) and
the fixtures tests of several packages use: ``tiny_cache``, a preprocessed cache for the tiny HypLiLoc model."""

import json
import os

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Two pytest-xdist workers share two cores: one intra-op thread each keeps them from fighting.
torch.set_num_threads(int(os.environ.get("HYPGEO_TEST_THREADS", "1")))


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    """A cache made for the tiny model (1024 points, 32 x 360 range image) from three small runs."""
    from hypliloc.data import preprocess as pp
    from tests.hypliloc.writers import oxford_run

    root = tmp_path_factory.mktemp("city")
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b", "run-c")):
        oxford_run(root / run, rng, n_scans=4, n_points=1100, t0=1_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a", "run-b"], "val": ["run-c"], "test": ["run-c"]}))
    return pp.preprocess("sim", root, config=pp.PRESETS["tiny"], workers=1, progress=False)
