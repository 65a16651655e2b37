"""Smoke test of benchmarks/attention_midpoint.py: the CLI runs at --quick sizes, its table is consistent, and the
old formula it times is the function the layer computes."""

from hypgeo import poincare
from tests.benchmarks.scripts import load_benchmark


def _load():
    return load_benchmark("attention_midpoint")


def test_quick_report(tmp_path):
    out = tmp_path / "sub" / "attention_midpoint.md"
    bench = _load()
    printed = bench.main(["--quick", "--out", str(out)])
    assert out.read_text() == printed
    assert poincare.attention_midpoint is not bench._old_midpoint  # the swap is undone
    rows = [line for line in printed.splitlines() if line.startswith("| quick")]
    assert len(rows) == 1
    cells = [cell.strip() for cell in rows[0].strip("|").split("|")]
    paper, old, new = (float(v) for v in cells[5:8])
    assert min(paper, old, new) > 0
    # ratios come from the unrounded times, the times are printed to 0.1 ms
    for ratio, a, b in ((cells[8], old, paper), (cells[9], new, paper), (cells[10], old, new)):
        assert (a - 0.05) / (b + 0.05) - 0.01 <= float(ratio.rstrip("x")) <= (a + 0.05) / max(b - 0.05, 1e-9) + 0.01
    assert float(cells[11]) < 1e-5
