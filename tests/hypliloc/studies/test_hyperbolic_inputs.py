"""examples/hypliloc/studies/hyperbolic_inputs.py: what exp_0 does to the nodes of each fusion block, on a small
cache."""

import json

import pytest

from tests.hypliloc.studies.scripts import load_study


@pytest.fixture(scope="module")
def module():
    return load_study("hyperbolic_inputs")


def test_the_paper_layout_rescales_every_node_by_one_number(module, tiny_cache, tmp_path, monkeypatch, capsys):
    """In the paper layout every node reaches the ball l2-normalised, so exp_0 is the constant rescaling
    tanh(sqrt(c)) / sqrt(c) (scale spread at float rounding); the record holds what the table prints, the command
    as given and relative paths only."""
    monkeypatch.chdir(tiny_cache.parent)
    out = tmp_path / "paper.json"
    argv = ["--cache", tiny_cache.name, "--model", "fusion_layout='paper'", "--scans", "3", "--out", str(out)]
    assert module.main(argv) == 0
    printed = capsys.readouterr().out
    record = json.loads(out.read_text())
    assert record["command"] == ["-m", "examples.hypliloc.studies.hyperbolic_inputs", *argv]
    assert record["cache"] == tiny_cache.name and record["scans"] == 3 and record["split"] == "val"
    assert record["network"]["model_overrides"] == {"fusion_layout": "paper"}
    assert record["network"]["config"]["fusion_layout"] == "paper"
    assert set(record["blocks"]) == {"1", "2"}
    for block in record["blocks"].values():
        assert block["c"] == pytest.approx(0.1)
        assert block["norm_median"] == pytest.approx(1.0, abs=1e-5)
        assert block["ball_median"] == pytest.approx(0.968, abs=1e-3)  # tanh(sqrt(0.1)) / sqrt(0.1)
        assert block["radius_median"] == pytest.approx(2.0, abs=1e-4)  # 2 |x|
        assert block["scale_spread"] < 1e-6
    assert module.table(record["blocks"]) in printed


def test_the_published_layout_bends_the_second_block(module, tiny_cache, capsys):
    assert module.main(["--cache", str(tiny_cache), "--scans", "3"]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| 2 |")]
    spread = float(rows[0].strip("|").split("|")[-1])
    assert spread > 0.01  # un-normalised nodes: exp_0 scales them by different amounts


def test_bad_arguments_exit_with_one_error_line(module, tiny_cache, tmp_path, capsys):
    for argv, message in (
        (["--cache", str(tiny_cache), "--scans", "0"], "--scans must be >= 1, got 0"),
        (["--cache", str(tiny_cache), "--out", str(tmp_path / "r.json")], "give --cache relative"),
        (["--cache", str(tiny_cache), "--model", "hyperbolic_branch=False"], "no hyperbolic branch"),
    ):
        with pytest.raises(SystemExit) as e:
            module.main(argv)
        assert e.value.code == 2 and message in capsys.readouterr().err, argv
    assert not (tmp_path / "r.json").exists()
