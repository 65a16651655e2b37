"""hypliloc.checkpoint: atomic writes, weights_only loading, RNG round trip, clear errors."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from hypliloc import checkpoint as C


def test_save_load_roundtrip_weights_only(tmp_path):
    state = {"format": C.FORMAT, "epoch": 3, "model": {"w": torch.arange(4.0)}, "config": {"lr": 1e-3, "x": [1, 2]}}
    path = C.atomic_save(state, tmp_path / "sub" / "last.pt")
    back = C.load_checkpoint(path)
    assert back["epoch"] == 3 and back["config"] == {"lr": 1e-3, "x": [1, 2]}
    assert torch.equal(back["model"]["w"], torch.arange(4.0))
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["last.pt"]  # no temporary left behind


def test_replace_is_atomic_on_failure(tmp_path):
    path = tmp_path / "last.pt"
    C.atomic_save({"format": C.FORMAT, "epoch": 1}, path)

    class Unsaveable:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        C.atomic_save({"format": C.FORMAT, "epoch": 2, "bad": Unsaveable()}, path)
    assert C.load_checkpoint(path)["epoch"] == 1  # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


class _Custom:
    pass


def test_load_rejects_pickled_objects_and_foreign_files(tmp_path):
    torch.save({"format": C.FORMAT, "obj": _Custom()}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        C.load_checkpoint(tmp_path / "evil.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a hypliloc checkpoint"):
        C.load_checkpoint(tmp_path / "foreign.pt")
    (tmp_path / "torn.pt").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ValueError, match="torn.pt"):
        C.load_checkpoint(tmp_path / "torn.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        C.load_checkpoint(tmp_path / "missing.pt")


def test_rng_state_roundtrip_through_a_weights_only_file(tmp_path):
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    np.random.normal()  # leaves a cached gaussian in numpy's state
    C.atomic_save({"format": C.FORMAT, "rng": C.rng_state()}, tmp_path / "r.pt")
    expected = (torch.rand(3), np.random.normal(size=3), np.random.rand(), random.random())
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    C.set_rng_state(C.load_checkpoint(tmp_path / "r.pt")["rng"])
    got = (torch.rand(3), np.random.normal(size=3), np.random.rand(), random.random())
    assert torch.equal(expected[0], got[0])
    np.testing.assert_array_equal(expected[1], got[1])
    assert expected[2:] == got[2:]
