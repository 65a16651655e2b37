"""hypliloc.memory: with keep_freed_memory a process reuses freed numpy temporaries instead of faulting in fresh
pages for each one (counted as minor page faults in a fresh subprocess, so the test process keeps its settings)."""

import subprocess
import sys

import pytest

CHILD = r"""
import resource, sys
import numpy as np
from hypliloc.memory import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory() is True
def round_of_temporaries():
    # ten live arrays of 1-3 MB, as one scan's ray casting holds, then all freed
    arrays = [np.ones((1_000_000 + 200_000 * k) // 8) for k in range(10)]
    del arrays
for _ in range(3):  # warm up: the first allocations fault in either way
    round_of_temporaries()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    round_of_temporaries()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_temporaries_are_reused():
    default, kept = faults("default"), faults("keep")
    # 50 rounds of 19 MB of fresh arrays are ~230k page faults of 4 KiB when every round starts on new pages;
    # kept, the rounds reuse the first round's blocks and fault almost never
    assert kept < 2000, (default, kept)
    assert default > 20 * kept + 20000, (default, kept)


def test_the_simulator_workers_keep_their_memory(monkeypatch):
    """Each simulator worker (and the one-process path) calls keep_freed_memory before its first scan."""
    from hypliloc.sim import simulator

    calls = []
    monkeypatch.setattr(simulator, "keep_freed_memory", lambda: calls.append(1) or True)
    simulator._init_worker(simulator.SimConfig.tiny(), None, [], None)
    assert calls == [1]
    simulator._WORKER.clear()
