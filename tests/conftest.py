"""Shared test settings: hypothesis profiles sized for a 2-core CI machine."""

import os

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
