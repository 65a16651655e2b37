"""benchmarks/device_check.py on a machine without CUDA: it says so in one ``error:`` line, still writes its JSON
(``"cuda": false`` and the reason) and exits 2; a mistake on its command line is one ``error:`` line and exit 2;
the part runner keeps to its budget (shares, skips, a timed-out command killed with its process group) and records
each command; ``--allow-cpu`` runs the cheapest part for real; its commands are ones the scripts they call accept;
its test list covers every test module that asks whether CUDA is present."""

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from tests.benchmarks.scripts import BENCHMARKS, load_benchmark

ROOT = BENCHMARKS.parent
PY = sys.executable


@pytest.fixture
def dc():
    return load_benchmark("device_check")


@pytest.fixture
def no_cuda(monkeypatch):
    """This process sees no CUDA device, whatever the machine has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def _paths(tmp_path):
    return ["--out", str(tmp_path / "out" / "check.json"), "--work", str(tmp_path / "work")]


def _fake_runner(calls):
    """A runner that runs nothing: records the command and its limit, answers success at once."""
    def run(argv, limit_s):
        calls.append((list(argv), limit_s))
        return {"argv": list(argv), "rc": 0, "seconds": 0.0, "limit_s": limit_s, "timed_out": False,
                "stdout_tail": "", "stderr_tail": ""}
    return run


def test_without_cuda_one_error_line_the_json_and_exit_2(dc, no_cuda, tmp_path, capsys):
    """No CUDA and no --allow-cpu: one stderr line naming torch and its CUDA build, nothing run, the JSON written
    with cuda false, the reason, the machine, and every part skipped for that reason."""
    calls = []
    assert dc.main(_paths(tmp_path), runner=_fake_runner(calls)) == 2
    assert calls == []
    err = capsys.readouterr().err
    built = torch.version.cuda or "none"
    assert err.splitlines() == [f"error: no CUDA device: torch.cuda.is_available() is False (torch "
                                f"{torch.__version__}, built with CUDA {built})"]
    report = json.loads((tmp_path / "out" / "check.json").read_text())
    assert report["cuda"] is False and report["status"] == "no_cuda"
    assert report["reason"] == (f"torch.cuda.is_available() is False (torch {torch.__version__}, built with CUDA "
                                f"{built})")
    assert report["device"]["torch"] == torch.__version__ and report["device"]["name"] is None
    assert report["device"]["cpu_model"] and report["device"]["cpu_count"] >= 1
    assert report["parts"] == {p: {"status": "skipped", "reason": "no CUDA device"} for p in dc.PARTS}


@pytest.mark.skipif(torch.cuda.is_available(), reason="with CUDA the wrapper would run the whole check")
def test_the_wrapper_without_cuda_exits_2_with_the_error_line(tmp_path):
    """The shell wrapper end to end, in a process of its own: exit status 2, the error line last on stderr."""
    env = {**os.environ, "DEVICE_CHECK_PY": PY}
    proc = subprocess.run(["bash", str(BENCHMARKS / "device_check.sh"), *_paths(tmp_path), "--parts", "bench"],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines()[-1].startswith("error: no CUDA device: torch.cuda.is_available() is False")
    report = json.loads((tmp_path / "out" / "check.json").read_text())
    assert report["cuda"] is False and list(report["parts"]) == ["bench"]


@pytest.mark.parametrize("flags, message", [
    (["--parts", "tests,gpu"], "argument --parts: unknown part 'gpu'; choose from tests,geometry,bench,train"),
    (["--parts", ""], "unknown part ''"),
    (["--budget-s", "0"], "--budget-s must be > 0, got 0"),
    (["--budget-s", "-5"], "--budget-s must be > 0, got -5"),
    (["--budget-s", "nan"], "--budget-s must be > 0, got nan"),
    (["--budget-s", "ten"], "argument --budget-s: invalid float value: 'ten'"),
    (["--sim-preset", "huge"], "argument --sim-preset: invalid choice: 'huge'"),
])
def test_mistakes_are_one_error_line_and_exit_2(dc, tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_:
        dc.main(_paths(tmp_path) + flags, runner=_fake_runner([]))
    assert exit_.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(errors) == 1 and message in errors[0], errors
    assert not (tmp_path / "out" / "check.json").exists()


def test_an_out_or_work_directory_that_cannot_be_made_is_one_error_line(dc, tmp_path, capsys):
    """--out under a file, --work under a file, --out an existing directory: one error line each, exit 2."""
    (tmp_path / "file").write_text("")
    cases = [
        (["--out", str(tmp_path / "file" / "x.json"), "--work", str(tmp_path / "w")],
         f"--out: cannot create directory '{tmp_path / 'file'}': '{tmp_path / 'file'}' is a file"),
        (["--out", str(tmp_path / "x.json"), "--work", str(tmp_path / "file" / "w")],
         "--work: cannot create directory"),
        (["--out", str(tmp_path), "--work", str(tmp_path / "w")], f"--out: '{tmp_path}' is a directory"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit) as exit_:
            dc.main(argv, runner=_fake_runner([]))
        assert exit_.value.code == 2
        errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
        assert len(errors) == 1 and message in errors[0], (errors, message)


def test_json_schema_and_budget_shares_with_a_fake_runner(dc, no_cuda, tmp_path, capsys):
    """--allow-cpu with every part: each part gets its share of what is left (unspent time passed on), its
    commands split that share by weight, and the JSON holds every documented field; exit 0 when all pass."""
    calls = []
    assert dc.main(_paths(tmp_path) + ["--allow-cpu", "--budget-s", "100"], runner=_fake_runner(calls)) == 0
    report = json.loads((tmp_path / "out" / "check.json").read_text())
    assert set(report) == {"schema", "command", "started", "cuda", "reason", "allow_cpu", "device", "budget_s",
                           "work", "elapsed_s", "status", "parts"}
    assert report["cuda"] is False and report["allow_cpu"] is True and report["status"] == "passed"
    assert report["reason"].startswith("torch.cuda.is_available() is False")
    assert set(report["device"]) >= {"name", "capability", "torch", "cuda", "cpu_model", "cpu_capability", "python"}
    assert list(report["parts"]) == list(dc.PARTS)
    for name, part in report["parts"].items():
        assert set(part) == {"status", "rc", "seconds", "limit_s", "steps", "results"}, name
        assert part["status"] == "passed" and part["rc"] == 0
        assert len(part["steps"]) == len(part["results"]) == len(dc.plan(name, "cpu", tmp_path, "tiny"))
        for step in part["steps"]:
            assert set(step) == {"argv", "rc", "seconds", "limit_s", "timed_out", "stdout_tail", "stderr_tail"}
    # the fake takes no time, so each part's share is of (about) the whole budget
    assert report["parts"]["tests"]["limit_s"] == pytest.approx(25, abs=0.5)
    assert report["parts"]["geometry"]["limit_s"] == pytest.approx(100 * 0.15 / 0.75, abs=0.5)
    assert report["parts"]["train"]["limit_s"] == pytest.approx(100, abs=0.5)
    # train's two commands, weights 1 and 2: simulate a third of the part's time, training what is then left
    simulate, train = [limit for argv, limit in calls if argv[3:4] in (["simulate"], ["train"])]
    assert simulate == pytest.approx(100 / 3, abs=0.5) and train == pytest.approx(100, abs=0.5)
    assert capsys.readouterr().err.splitlines()[-1].startswith("device check: passed on the CPU")


def test_parts_the_budget_cannot_hold_are_skipped_with_the_reason(dc, no_cuda, tmp_path):
    calls = []
    assert dc.main(_paths(tmp_path) + ["--allow-cpu", "--budget-s", "4", "--parts", "train,tests"],
                   runner=_fake_runner(calls)) == 1
    assert calls == []
    report = json.loads((tmp_path / "out" / "check.json").read_text())
    assert list(report["parts"]) == ["tests", "train"]  # the documented order, whatever the order asked
    assert report["status"] == "failed"
    for part in report["parts"].values():
        assert part["status"] == "skipped"
        assert re.fullmatch(r"budget: \d+ s of 4 s left, this part's share \d+ s is under the \d+ s it needs",
                            part["reason"]), part["reason"]


def test_a_failing_command_ends_its_part_and_keeps_pytests_counts(dc, tmp_path):
    """A command that exits 3 ends the part (the next is not run) with its output tails; pytest's counts are
    read from a failed run too, the other readers give nothing for a failed command."""
    summary = "===== 1 failed, 2 passed, 3 skipped in 0.50s ====="
    steps = [dc.Step([PY, "-c", f"import sys; print({summary!r}); print('err', file=sys.stderr); sys.exit(3)"],
                     read=dc._pytest_counts),
             dc.Step([PY, "-c", "print('never')"])]
    part = dc.run_part(steps, 60, tmp_path)
    assert part["status"] == "failed" and part["rc"] == 3 and len(part["steps"]) == 1
    step = part["steps"][0]
    assert step["stdout_tail"] == summary + "\n" and step["stderr_tail"] == "err\n" and step["timed_out"] is False
    assert part["results"] == [{"failed": 1, "passed": 2, "skipped": 3, "seconds": 0.5}]
    assert dc._bench_json({**step, "stdout_tail": '{"fps": 1.0}'}, tmp_path) is None
    assert dc._bench_json({**step, "rc": 0, "stdout_tail": 'precision: x\n{"fps": 1.0}\n'}, tmp_path) == {"fps": 1.0}


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"  # a zombie is dead
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_command_over_its_limit_is_killed_with_its_children(dc, tmp_path):
    """The step's limit is the part's time left split by weight (1 of 3 here); at the limit the command and the
    child it started are killed, the record says timed out, and the part stops."""
    child = tmp_path / "child.pid"
    sleeper = (f"import subprocess, sys, time; p = subprocess.Popen([sys.executable, '-c', 'import time; "
               f"time.sleep(60)']); open({str(child)!r}, 'w').write(str(p.pid)); print('started', flush=True); "
               "time.sleep(60)")
    steps = [dc.Step([PY, "-c", sleeper]), dc.Step([PY, "-c", "print('never')"], weight=2.0)]
    start = time.perf_counter()
    part = dc.run_part(steps, 6, tmp_path)
    assert time.perf_counter() - start < 20
    (step,) = part["steps"]
    assert part["status"] == "timed_out" and part["rc"] is None and step["timed_out"] is True
    assert step["limit_s"] == pytest.approx(2.0, abs=0.1) and step["stdout_tail"] == "started\n"
    deadline = time.monotonic() + 5
    while _alive(int(child.read_text())) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(int(child.read_text()))


def test_allow_cpu_runs_the_tests_part_for_real(dc, no_cuda, tmp_path):
    """The cheapest part, end to end on the CPU: pytest runs the CUDA tests of test_devices.py (skipped here) and
    the meta-device check, and the part reports pytest's counts."""
    assert dc.main(_paths(tmp_path) + ["--allow-cpu", "--parts", "tests", "--budget-s", "200"]) == 0
    report = json.loads((tmp_path / "out" / "check.json").read_text())
    part = report["parts"]["tests"]
    assert part["status"] == "passed" and part["steps"][0]["argv"][-3:] == list(dc.CPU_TESTS)
    (counts,) = part["results"]
    assert counts["passed"] >= 1 and counts["passed"] + counts.get("skipped", 0) >= 2, counts


def test_the_commands_are_ones_their_scripts_accept(dc, tmp_path):
    """Every hypliloc command of the CUDA plan parses with hypliloc's own parser, and names the device; bench
    covers paper and tiny in float32 and bf16, each named; train runs the tiny preset 2 epochs on the simulated
    city."""
    from hypliloc.cli import build_parser

    for part in ("bench", "train"):
        for step in dc.plan(part, "cuda", tmp_path, "small"):
            command = step.argv[3]
            args = build_parser(only=command).parse_args(step.argv[3:])
            assert getattr(args, "device", "cuda") == "cuda"
    bench = [build_parser(only="bench").parse_args(step.argv[3:])
             for step in dc.plan("bench", "cuda", tmp_path, "small")]
    # float32 named as such: bench's default (auto) would choose bfloat16 on a GPU that computes it
    assert sorted((a.preset, a.amp) for a in bench) == [("paper", "bf16"), ("paper", "none"), ("tiny", "bf16"),
                                                        ("tiny", "none")]
    assert all(a.json for a in bench)
    simulate, train = (step.argv for step in dc.plan("train", "cuda", tmp_path, "small"))
    assert simulate[simulate.index("--preset") + 1] == "small"
    assert train[train.index("--preset") + 1] == "tiny" and train[train.index("--epochs") + 1] == "2"
    geometry = [step.argv for step in dc.plan("geometry", "cuda", tmp_path, "small")]
    assert [a[a.index("--speed-dtype") + 1] for a in geometry] == ["float32", "bfloat16"]
    assert all(a[a.index("--device") + 1] == "cuda" for a in geometry)


def test_the_geometry_part_reads_the_speed_table_of_a_bfloat16_run(dc, tmp_path):
    """benchmarks/geometry.py --speed-dtype bfloat16 (on the CPU, quick sizes) heads its speed table with the dtype,
    and the part's reader turns the table into one row per op."""
    geometry = load_benchmark("geometry")
    report = tmp_path / "geometry-bfloat16.md"
    geometry.main(["--quick", "--no-compiled", "--device", "cpu", "--speed-dtype", "bfloat16", "--out", str(report)])
    assert "## Speed (forward + backward, 2,048 x 16 bfloat16, median" in report.read_text()
    (step,) = [s for s in dc.plan("geometry", "cpu", tmp_path, "tiny") if "bfloat16" in s.argv]
    rows = step.read({"rc": 0}, tmp_path)
    assert step.read({"rc": 1}, tmp_path) is None  # a failed run may have left an older report
    assert [row["op"] for row in rows] == list(geometry.SPEED_OPS)
    assert all(row["geoopt_ms"] > 0 and row["hypgeo_ms"] > 0 for row in rows)


def test_the_test_list_covers_every_test_module_that_asks_for_cuda(dc):
    """A test module that calls torch.cuda.is_available() runs or changes on CUDA: it is one of TEST_TARGETS, or
    left out with a reason; every target exists."""
    asking = {p.relative_to(ROOT).as_posix() for p in (ROOT / "tests").rglob("test_*.py")
              if "torch.cuda.is_available()" in p.read_text() and p.name != Path(__file__).name}
    targets = {t.split("::")[0] for t in dc.TEST_TARGETS}
    assert asking <= targets | set(dc.TESTS_LEFT_OUT), asking - targets - set(dc.TESTS_LEFT_OUT)
    assert all((ROOT / t).is_file() for t in targets | set(dc.TESTS_LEFT_OUT))
