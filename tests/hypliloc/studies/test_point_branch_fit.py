"""examples/hypliloc/studies/point_branch_fit.py: argument checks, the JSON it writes, what each variant feeds the
network."""

import json

import pytest
import torch

from tests.hypliloc.studies.scripts import load_study


@pytest.fixture(scope="module")
def module():
    return load_study("point_branch_fit")


@pytest.mark.parametrize("argv, needle", [
    (["--steps", "0"], "--steps"), (["--lr", "-1"], "--lr"), (["--scans", "999"], "999"),
])
def test_bad_arguments_are_one_line_naming_the_value(module, tiny_cache, argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(tiny_cache), *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_a_folder_that_is_no_cache_is_refused(module, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(tmp_path)])
    assert e.value.code == 2
    assert str(tmp_path) in capsys.readouterr().err


def test_the_json_holds_every_variant_and_the_constant_pose(module, tiny_cache, tmp_path):
    out = tmp_path / "fit.json"
    assert module.main(["--cache", str(tiny_cache), "--scans", "4", "--steps", "2", "--batch", "2",
                        "--threads", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["variants"]) == set(module.VARIANTS)
    scans = module.load_scans(tiny_cache, 4, 0)
    assert result["constant_t_l1"] == pytest.approx((scans["t"] - scans["t"].mean(0)).abs().mean().item())
    for name, run in result["variants"].items():
        assert (run["sampling"], run["shuffled"]) == module.VARIANTS[name]
        assert run["curve"][-1]["step"] == 2 and run["t_l1_eval_mode"] >= 0
    assert result["machine"]["cpu_capability"] and result["versions"]["torch"]


def test_shuffling_changes_the_prefix_centroids_and_not_the_fixed_ones(module, tiny_cache, monkeypatch):
    """The property the variants exist for: with prefix sampling, a shuffled cloud gives the SA layer other
    centroids at every step, the fixed one the same."""
    from hypliloc.model.pointnet2 import SetAbstraction

    seen = []
    forward = SetAbstraction.forward

    def spy(self, xyz, feats):
        if feats is None:
            seen.append(xyz[:, : self.num_centroids].clone())
        return forward(self, xyz, feats)

    monkeypatch.setattr(SetAbstraction, "forward", spy)
    scans = module.load_scans(tiny_cache, 2, 0)
    scans = {k: v[:1] for k, v in scans.items()}  # one scan: every batch holds copies of it
    for variant, differ in (("prefix-shuffled", True), ("prefix-fixed", False)):
        seen.clear()
        module.fit(variant, scans, steps=2, batch=1, lr=1e-3, seed=0, checkpoints=1)
        first, second = seen[0], seen[1]  # the two training steps' inputs (scoring comes after)
        assert (not torch.equal(first, second)) is differ, variant
