"""examples/hypliloc/studies/cache_variant.py: its overrides win over the probe's own settings; a bad one is one
line."""

import json

import pytest

from tests.hypliloc.studies.scripts import load_study

FAST = ["processes=1", "batch_size=2", "eval_batch_size=4"]


@pytest.fixture(scope="module")
def module():
    return load_study("cache_variant")


def test_an_override_of_the_probes_own_setting_wins_and_the_record_says_so(module, tiny_cache, tmp_path):
    module.main(["p", "--cache", str(tiny_cache), "--epochs", "2", "--out", str(tmp_path / "runs"),
                 "--record", str(tmp_path / "records"), "--override", *FAST, "eval_every=1"])
    epochs = (tmp_path / "records" / "p" / "epochs.csv").read_text().splitlines()
    header = epochs[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in epochs[1:]]
    assert [float(r["epoch"]) for r in rows] == [1.0, 2.0]
    assert all(r["val/t_mean"] for r in rows)  # validated after both epochs, not only after the last
    metrics = json.loads((tmp_path / "records" / "p" / "metrics.json").read_text())
    assert metrics["heads"] and metrics["mean"]["n"] > 0


@pytest.mark.parametrize("override", ["epoch=3", "batch_size=zero"])
def test_a_bad_override_is_one_error_line(module, tiny_cache, tmp_path, override, capsys):
    with pytest.raises(SystemExit) as e:
        module.main(["p", "--cache", str(tiny_cache), "--out", str(tmp_path), "--override", override])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
    assert not (tmp_path / "p").exists()
