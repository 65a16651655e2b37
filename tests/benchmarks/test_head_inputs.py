"""benchmarks/head_inputs.py: the pose heads' input statistics on a small cache."""

import json

import numpy as np
import pytest

from tests.benchmarks.scripts import load_benchmark, markdown_table
from tests.hypliloc.writers import oxford_run


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A cache for the tiny model (1024 points, 32 x 360 image) of three small runs."""
    from hypliloc.data import preprocess as pp

    root = tmp_path_factory.mktemp("city")
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b", "run-c")):
        oxford_run(root / run, rng, n_scans=4, n_points=1100, t0=1_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a", "run-b"], "val": ["run-c"], "test": ["run-c"]}))
    return pp.preprocess("sim", root, config=pp.PRESETS["tiny"], workers=1, progress=False)


def _rows(capsys):
    text = capsys.readouterr().out
    return {row[0]: [float(x) for x in row[1:5]] + [float(x) for x in row[5].split(" / ")]
            for row in markdown_table(text, "scans of")}


@pytest.mark.parametrize("layout", ["paper", "published"])
def test_every_head_is_reported_and_the_paper_layout_feeds_the_fused_head_unit_vectors(cache, capsys, layout):
    module = load_benchmark("head_inputs")
    assert module.main(["--cache", str(cache), "--preset", "tiny", "--model", f"fusion_layout='{layout}'",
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


def test_bad_arguments_exit_with_one_error_line(cache, capsys):
    module = load_benchmark("head_inputs")
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(cache), "--scans", "1"])
    assert e.value.code == 2 and "error: --scans must be >= 2" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        module.main(["--cache", str(cache / "missing"), "--preset", "tiny"])
    assert e.value.code == 2 and "missing" in capsys.readouterr().err
