"""examples/hypliloc/studies/bench_record.py: the sentence it gives a record, its argument checks, and the README's
FPS line against every committed record under docs/runs/bench."""

import json
import subprocess
import sys

import pytest

from tests.hypliloc.studies.scripts import ROOT, load_study

RECORDS = sorted(p for p in (ROOT / "docs" / "runs" / "bench").glob("*/bench.json"))


def _result(fps, ms, native, bf16):
    return {"fps": fps, "latency_ms": ms, "cpu_model": "Some CPU", "cpu_capability": "AVX2", "threads": 2,
            "bf16_native": native, "bf16": bf16}


def test_describe_names_the_cpu_and_both_precisions():
    br = load_study("bench_record")
    record = {"env": {"ATEN_CPU_CAPABILITY": "avx2"}, "float32": _result(20.04, 49.9, False, False),
              "bf16": _result(1.5, 666.7, False, True)}
    assert br.describe(record) == ("Some CPU (ATen AVX2, bfloat16 emulated, 2 threads, env ATEN_CPU_CAPABILITY=avx2): "
                                   "20.0 FPS in float32 (49.9 ms), 1.5 FPS under bfloat16 autocast (666.7 ms)")


@pytest.mark.parametrize("flags", [["--runs", "0"], ["--warmup", "-1"]])
def test_bad_counts_are_one_error_line(tmp_path, flags):
    proc = subprocess.run([sys.executable, "-m", "examples.hypliloc.studies.bench_record", "--out", str(tmp_path / "r"),
                           *flags], capture_output=True, text=True, timeout=60, cwd=ROOT)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and last.startswith("python -m examples.hypliloc.studies.bench_record: error:")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("path", RECORDS, ids=[p.parent.name for p in RECORDS])
def test_the_readme_quotes_every_committed_bench_record(path):
    br = load_study("bench_record")
    record = json.loads(path.read_text())
    assert record["float32"]["bf16"] is False and record["bf16"]["bf16"] is True
    assert record["float32"]["cpu_capability"] == record["bf16"]["cpu_capability"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert br.describe(record) in readme, f"README.md lacks: {br.describe(record)}"
