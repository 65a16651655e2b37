"""benchmarks/timing_cli.py, the options and report plumbing of the timing benchmarks: counts below 1 are refused
with one ``error:`` line and exit code 2 (in every script that uses it), ``--threads`` sets torch's thread count,
and the report is printed as it is and written to ``--out`` with its parents."""

import argparse
import dataclasses

import pytest
import torch

from tests.benchmarks.scripts import load_benchmark

# Every script on the shared options, with the count options it checks.
SCRIPTS = {
    "distributions": ("--repeats", "--threads"),
    "geometry": ("--repeats", "--threads"),
    "attention_midpoint": ("--repeats", "--threads"),
    "row_blocks": ("--repeats", "--threads", "--rows"),
    "transform_cost": ("--repeats", "--threads", "--rows", "--dim"),
}


def _cli():
    return load_benchmark("timing_cli")


def _parser(**options) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bench")
    parser.add_argument("--rows", type=int, default=8)
    _cli().add_options(parser, **options)
    return parser


def _error_line(err: str) -> str:
    (line,) = [line for line in err.splitlines() if "error:" in line]
    return line


@pytest.mark.parametrize("script, flag", [(s, f) for s, flags in SCRIPTS.items() for f in flags])
@pytest.mark.parametrize("value", ["0", "-3"])
def test_every_script_refuses_a_count_below_one(script, flag, value, capsys):
    threads = torch.get_num_threads()
    with pytest.raises(SystemExit) as e:
        load_benchmark(script).main([flag, value])
    assert e.value.code == 2
    assert _error_line(capsys.readouterr().err).endswith(f"error: {flag} must be >= 1, got {value}")
    assert torch.get_num_threads() == threads


def test_counts_are_checked_threads_first_and_before_any_thread_count_is_set(capsys):
    threads = torch.get_num_threads()
    with pytest.raises(SystemExit) as e:
        _cli().parse(_parser(), ["--threads", "0", "--repeats", "0", "--rows", "0"], "rows")
    assert e.value.code == 2 and _error_line(capsys.readouterr().err) == "bench: error: --threads must be >= 1, got 0"
    with pytest.raises(SystemExit):
        _cli().parse(_parser(), ["--threads", str(threads + 1), "--rows", "-1"], "rows")
    assert _error_line(capsys.readouterr().err) == "bench: error: --rows must be >= 1, got -1"
    assert torch.get_num_threads() == threads


def test_rows_are_only_checked_when_named(capsys):
    assert _cli().parse(_parser(), ["--rows", "0"]).rows == 0


def test_options_defaults_and_threads(monkeypatch):
    cli = _cli()
    args = cli.parse(_parser(), [])
    assert (args.out, args.quick, args.repeats, args.threads) == (None, False, None, None)
    args = cli.parse(_parser(quick=False, repeats=5), [])
    assert args.repeats == 5 and not hasattr(args, "quick")
    set_to = []
    monkeypatch.setattr(torch, "set_num_threads", set_to.append)
    assert cli.parse(_parser(), ["--threads", "3"]).threads == 3 and set_to == [3]


def test_preset_picks_quick_and_replaces_repeats():
    @dataclasses.dataclass(frozen=True)
    class Config:
        size: int
        repeats: int

    presets = {"full": Config(100, 5), "quick": Config(2, 1)}
    cli = _cli()
    assert cli.preset(presets, cli.parse(_parser(), [])) == Config(100, 5)
    assert cli.preset(presets, cli.parse(_parser(), ["--quick"])) == Config(2, 1)
    assert cli.preset(presets, cli.parse(_parser(), ["--quick", "--repeats", "4"])) == Config(2, 4)


def test_command_and_report_head():
    cli = _cli()
    assert cli.command("/x/benchmarks/geometry.py", []) == "python -m benchmarks.geometry"
    assert cli.command("geometry.py", ["--quick", "--out", "a b.md"]) == "python -m benchmarks.geometry --quick --out a b.md"
    assert cli.report_head("Title", "cmd", "2024-01-02 03:04 UTC", "here") == [
        "# Title", "", "Command: `cmd`  ", "Started: 2024-01-02 03:04 UTC  ", "Machine: here", ""
    ]


def test_machine_names_cores_threads_and_each_library():
    import hypgeo

    line = _cli().machine(hypgeo)
    assert f" logical cores, ATen {torch.backends.cpu.get_cpu_capability()}, " in line
    assert ", torch " in line and f"(intra-op threads: {torch.get_num_threads()})" in line
    assert f", hypgeo {hypgeo.__version__}, Python " in line and "; 1-minute load average at the start: " in line


def test_cpu_capability_names_the_bf16_units_from_the_cpu_flags(tmp_path, monkeypatch):
    import builtins

    real_open = builtins.open
    for flags, units in (("fpu avx2 amx_tile avx512_bf16", "AMX + AVX512-BF16"), ("fpu avx2", "no AMX/AVX512-BF16")):
        info = tmp_path / "cpuinfo"
        info.write_text(f"model name\t: X\nflags\t\t: {flags}\n")
        monkeypatch.setattr(builtins, "open", lambda p, *a, **k: real_open(info if p == "/proc/cpuinfo" else p, *a, **k))
        assert _cli().cpu_capability() == f"ATen {torch.backends.cpu.get_cpu_capability()}, {units}"
        monkeypatch.setattr(builtins, "open", real_open)


def test_publish_prints_the_report_and_writes_it_with_its_parents(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "report.md"
    assert _cli().publish("# report\n", out) == "# report\n"
    assert capsys.readouterr().out == "# report\n" and out.read_text() == "# report\n"
    assert _cli().publish("# again\n", None) == "# again\n" and capsys.readouterr().out == "# again\n"
