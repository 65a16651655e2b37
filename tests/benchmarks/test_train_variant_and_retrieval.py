"""Smoke runs of examples/hypliloc/studies/train_variant.py and examples/hypliloc/studies/retrieval.py on the tiny simulated city."""

import re
import sys

import pytest

from tests.benchmarks.scripts import load_study


@pytest.fixture(scope="module")
def variant_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("variant")
    data, out = root / "sim", root / "runs"
    argv = ["train_variant.py", "smoke", "--out", str(out), "--data", str(data), "--sim-preset", "tiny",
            "--epochs", "1", "--override", "batch_size=2", "num_workers=0", "eval_batch_size=4"]
    return data, out, argv


def test_train_variant_trains_evaluates_and_reports(variant_run, monkeypatch, capsys):
    data, out, argv = variant_run
    monkeypatch.setattr(sys, "argv", argv)
    load_study("train_variant").main()
    text = capsys.readouterr().out
    assert "\nepoch 1: t_l1/fused " in text
    m = re.search(r"RESULT smoke: test t ([\d.]+)/([\d.]+) m r ([\d.]+)/([\d.]+) deg; baseline ([\d.]+) m; ratio ([\d.]+)",
                  text)
    assert m, text
    t_mean, baseline, ratio = float(m.group(1)), float(m.group(5)), float(m.group(6))
    assert ratio == pytest.approx(t_mean / baseline, abs=0.006)
    assert (out / "smoke" / "metrics.json").is_file() and (out / "smoke" / "train" / "best.pt").is_file()


def test_retrieval_table(variant_run, monkeypatch, capsys):
    data, _, argv = variant_run
    if not (data / "hypliloc_cache").exists():  # run alone: make the cache first
        monkeypatch.setattr(sys, "argv", argv)
        load_study("train_variant").main()
        capsys.readouterr()
    cache = next(p for p in (data / "hypliloc_cache").iterdir() if p.is_dir())
    monkeypatch.setattr(sys, "argv", ["retrieval.py", "--cache", str(cache)])
    load_study("retrieval").main()
    rows = {line.split(" | ")[0].strip("| "): line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and "---" not in line}
    assert set(rows) >= {"nearest sph input", "nearest points input", "constant mean pose",
                         "nearest training position (oracle)"}
    oracle = float(rows["nearest training position (oracle)"].split("|")[2])
    baseline = float(rows["constant mean pose"].split("|")[2])
    assert 0 <= oracle < baseline
