"""hypliloc bench: the JSON it prints (of the default preset, tiny), the memory reading, the per-module timing
(tiny preset, few runs)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from hypliloc import bench as B


def test_measure_in_process_reports_consistent_numbers():
    r = B.measure("tiny", runs=2, warmup=1, threads=1)
    assert r["fps"] == pytest.approx(1000.0 / r["latency_ms"])
    assert r["latency_p90_ms"] >= r["latency_ms"] > 0
    assert r["peak_memory_mb"] > 50  # the interpreter + torch + weights
    assert r["inference_memory_mb"] >= 0 and r["memory_method"].startswith("VmHWM")
    assert r["threads"] == 1 and r["device"].startswith("cpu")
    base = B.measure("tiny", "base", runs=1, warmup=0, threads=1)
    assert base["variant"] == "base" and base["params_m"] < r["params_m"]


def test_cli_json_runs_both_models_in_subprocesses():
    # no --preset: bench measures the default preset, tiny (the model hypliloc train trains by default)
    proc = subprocess.run(
        [sys.executable, "-m", "hypliloc", "bench", "--json", "--runs", "1", "--warmup", "0", "--threads", "1"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    for key in ("fps", "latency_ms", "peak_memory_mb", "base_fps", "device"):
        assert key in r and r[key] is not None
    assert r["base_params_m"] < r["params_m"] and r["preset"] == "tiny"
    # the machine and the precision decided for it (--amp auto: bfloat16 only where native)
    assert r["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and r["cpu_model"]
    assert r["threads"] == 1 and isinstance(r["bf16_native"], bool) and r["bf16_native_reason"]
    assert r["precision"]["requested"] == "auto" and r["bf16"] == r["bf16_native"]
    assert r["precision"]["resolved"] == ("bf16" if r["bf16_native"] else "none")
    assert proc.stderr.startswith("precision: ")


@pytest.mark.parametrize("flags, message", [
    (["--bf16", "--amp", "none"], "--bf16 is --amp bf16; it contradicts --amp none"),
    (["--device", "gpu"], "unknown device 'gpu'"),
    (["--threads", "0"], "--threads must be >= 1"),
] + ([] if torch.cuda.is_available() else [(["--device", "cuda"], "torch.cuda.is_available() is False")]))
def test_cli_mistakes_are_one_error_line(flags, message):
    proc = subprocess.run([sys.executable, "-m", "hypliloc", "bench", "--preset", "tiny", "--runs", "1", *flags],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [proc.stderr.strip()] and message in proc.stderr


def test_module_times_cover_the_forward():
    torch.manual_seed(0)
    model = B.build_bench_model("tiny").eval()
    rows = B.module_times(model, B.make_inputs(model.config, torch.device("cpu")), runs=1)
    names = [n for n, _, _ in rows]
    assert names[0] == "(whole forward)" and "backbones.3d" in names and "blocks.0" in names
    whole_wall, whole_cpu = rows[0][1], rows[0][2]
    assert 0 < sum(w for _, w, _ in rows[1:]) <= whole_wall * 1.05
    assert 0 < sum(c for _, _, c in rows[1:]) <= whole_cpu * 1.05 + 1.0


def test_profile_report_tables():
    text = B.profile_report("tiny", runs=1, threads=1, row_limit=5)
    assert "| backbones.3d |" in text and "Top operators by self CPU time" in text


def test_bad_arguments():
    with pytest.raises(ValueError, match="runs"):
        B.measure("tiny", runs=0)
    with pytest.raises(ValueError, match="threads"):
        B.measure("tiny", runs=1, threads=0)
    with pytest.raises(ValueError, match="preset"):
        B.measure("nope", runs=1)


def _casts(fn) -> int:
    from torch.profiler import profile

    with profile() as prof:
        fn()
    return sum(e.count for e in prof.key_averages() if e.key == "aten::_to_copy")


def test_bf16_region_casts_the_weights_once():
    layer = torch.nn.Linear(8, 4)
    x = torch.randn(2, 8)
    with B.inference_context("cpu", bf16=True):
        first = layer(x)
        assert _casts(lambda: layer(x)) == 1  # the input only: weight and bias reuse the first forward's copies
        assert first.dtype == torch.bfloat16
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        layer(x)
        assert _casts(lambda: layer(x)) == 3  # inference_mode: autocast casts the weight and bias every time
        torch.testing.assert_close(layer(x), first, rtol=0, atol=0)
    with B.inference_context("cpu", bf16=False):
        assert torch.is_inference_mode_enabled() and layer(x).dtype == torch.float32


@pytest.mark.benchmark  # inductor compiles the tiny model: 20 s with its disk cache warm, minutes cold
def test_measure_compiled_reports_the_compile_time():
    eager = B.measure("tiny", runs=1, warmup=0, threads=1, overrides={"sampling": "prefix"})
    compiled = B.measure("tiny", runs=2, warmup=1, threads=1, overrides={"sampling": "prefix"}, compile=True)
    assert eager["compile_s"] is None and compiled["compile_s"] > 0
    assert compiled["params_m"] == eager["params_m"] and compiled["fps"] > 0
