"""examples/hypliloc/studies/head_inputs.py: the pose heads' input statistics on a small cache."""

import json

import numpy as np
import pytest

from tests.benchmarks.scripts import markdown_table
from tests.hypliloc.studies.scripts import load_study


def _rows(capsys):
    text = capsys.readouterr().out
    return {row[0]: [float(x) for x in row[1:5]] + [float(x) for x in row[5].split(" / ")]
            for row in markdown_table(text, "scans of")}


@pytest.mark.parametrize("layout", ["paper", "published"])
def test_every_head_is_reported_and_the_paper_layout_feeds_the_fused_head_unit_vectors(tiny_cache, capsys, layout):
    module = load_study("head_inputs")
    assert module.main(["--cache", str(tiny_cache), "--preset", "tiny", "--model", f"fusion_layout='{layout}'",
                        "--scans", "8", "--batch-size", "3"]) == 0
    rows = _rows(capsys)
    assert set(rows) == {"3d", "sph", "fused"}
    for name, (mean_abs, spread, l2, l1, out_t, out_q) in rows.items():
        assert all(np.isfinite([mean_abs, spread, l2, l1, out_t, out_q])), name
        assert 0 < mean_abs <= l2 <= l1 and spread > 0, name
    if layout == "paper":  # a mean of l2-normalised nodes: at most 1 for every scan, so on average too
        assert rows["fused"][2] <= 1.0 + 1e-6
    else:
        assert rows["fused"][2] > 1.0


def test_bad_arguments_exit_with_one_error_line(tiny_cache, capsys):
    module = load_study("head_inputs")
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(tiny_cache), "--scans", "1"])
    assert e.value.code == 2 and "error: --scans must be >= 2" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(tiny_cache / "missing"), "--preset", "tiny"])
    assert e.value.code == 2 and "missing" in capsys.readouterr().err


def test_out_writes_a_record_of_what_the_table_prints_with_relative_paths(tiny_cache, tmp_path, monkeypatch, capsys):
    module = load_study("head_inputs")
    monkeypatch.chdir(tiny_cache.parent)
    out = tmp_path / "record.json"
    argv = ["--cache", tiny_cache.name, "--preset", "tiny", "--scans", "4", "--batch-size", "2", "--out", str(out)]
    assert module.main(argv) == 0
    printed = capsys.readouterr().out
    record = json.loads(out.read_text())
    assert record["command"] == ["-m", "examples.hypliloc.studies.head_inputs", *argv]
    assert (record["cache"], record["split"], record["scans"], record["batch_size"]) == (tiny_cache.name, "train", 4, 2)
    assert record["network"]["preset"] == "tiny" and record["network"]["checkpoint"] is None
    assert record["network"]["config"]["fusion_layout"] == "published"
    assert set(record["git"]) == {"commit", "dirty"} and record["machine"]["cores"] >= 1
    assert module.table(record["heads"]) in printed


def test_out_refuses_an_absolute_cache(tiny_cache, tmp_path, capsys):
    module = load_study("head_inputs")
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(tiny_cache), "--preset", "tiny", "--out", str(tmp_path / "r.json")])
    assert e.value.code == 2 and "relative paths only: give --cache relative" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()
