"""benchmarks/transform_cost.py: a tiny run gives one row per op with every mode, ratios from its own times."""

import re

from tests.benchmarks.scripts import load_benchmark


def test_tiny_run_reports_every_op_and_mode(tmp_path):
    module = load_benchmark("transform_cost")
    out = tmp_path / "cost.md"
    report = module.main(["--rows", "64", "--dim", "4", "--repeats", "1", "--no-compile", "--out", str(out)])
    assert out.read_text() == report
    for op in module.OPS:
        assert re.search(rf"^\| {op} \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+x \| [\d.]+x \|$", report, re.M), report


def test_ratios_and_compile_seconds_come_from_the_measured_times():
    module = load_benchmark("transform_cost")
    results = [{"op": "dist", "eager": 0.010, "vjp": 0.025, "compile": 0.005, "geoopt": 0.040, "compile_s": 12.34}]
    report = module.render(results, "cmd", 8, 2, 1)
    assert "| dist | 10.0 | 25.0 | 5.0 | 40.0 | 2.50x | 0.50x | 4.00x | 12.3 |" in report, report
