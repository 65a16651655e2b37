"""A smoke run of examples/hypliloc/studies/retrieval.py on a small cache: its table's rows, the oracle below the
constant pose."""

import sys

from tests.hypliloc.studies.scripts import load_study


def test_retrieval_table(tiny_cache, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["retrieval.py", "--cache", str(tiny_cache)])
    load_study("retrieval").main()
    rows = {line.split(" | ")[0].strip("| "): line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and "---" not in line}
    assert set(rows) >= {"nearest sph input", "nearest points input", "constant mean pose",
                         "nearest training position (oracle)"}
    oracle = float(rows["nearest training position (oracle)"].split("|")[2])
    baseline = float(rows["constant mean pose"].split("|")[2])
    assert 0 <= oracle < baseline
