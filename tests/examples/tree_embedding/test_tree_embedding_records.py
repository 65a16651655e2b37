"""examples/tree_embedding: smoke runs of bench.py and scrutiny.py write where they are told and leave the committed
results.md and scrutiny.md alone; bad values and misplaced flags are one error line; Ctrl-C is one line."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "tree_embedding"
sys.path.insert(0, str(EXAMPLE))

import bench  # noqa: E402
import scrutiny  # noqa: E402
from tree_embedding import report  # noqa: E402
from tree_embedding.trees import balanced_tree  # noqa: E402


def porcelain() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--", str(EXAMPLE)], cwd=EXAMPLE, capture_output=True,
                          text=True, check=True).stdout


class _InlinePool:
    """Stands in for multiprocessing's pool: the same imap, in this process (so monkeypatches apply)."""

    def __init__(self, jobs, initializer=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def imap(self, fn, tasks, chunksize=1):
        return map(fn, tasks)


class _Context:
    Pool = _InlinePool


def test_bench_tiny_run_writes_its_out_and_leaves_the_folder_alone(tmp_path, capsys):
    before = porcelain()
    out = tmp_path / "tiny.md"
    assert bench.main(["--preset", "tiny", "--dims", "2", "--out", str(out)]) == 0
    assert "| hypgeo |" in out.read_text()
    err = capsys.readouterr().err
    assert "[1/" in err and "MAP (hypernyms)" in err  # a line per training on stderr
    assert porcelain() == before


def test_scrutiny_smoke_run_writes_the_default_under_runs_and_leaves_the_folder_alone(tmp_path, monkeypatch):
    before = porcelain()
    monkeypatch.setattr(scrutiny, "DEFAULT_OUT", tmp_path / "runs" / "scrutiny.md")
    monkeypatch.setattr(scrutiny, "balanced_tree", lambda b, d: balanced_tree(2, 5))  # a small tree, same code
    monkeypatch.setattr(scrutiny.multiprocessing, "get_context", lambda method: _Context)
    assert scrutiny.main(["--steps", "2", "--geometries", "hypgeo"]) == 0
    text = (tmp_path / "runs" / "scrutiny.md").read_text()
    assert text.count("| hypgeo |") == len(scrutiny.SETTINGS)
    assert porcelain() == before


@pytest.mark.parametrize("module, argv, message", [
    (bench, ["--preset", "tiny"], "--out is required"),
    (bench, ["--out", str(EXAMPLE / "results.md")], "beside the committed record; pass --update-committed"),
    (bench, ["--update-committed", "--preset", "tiny"], "it takes no --out, --steps or --preset"),
    (bench, ["--out", str(EXAMPLE.parents[1] / "tests")], "is a folder"),
    (scrutiny, ["--out", str(EXAMPLE / "scrutiny.md")], "beside the committed record; pass --update-committed"),
    (scrutiny, ["--update-committed", "--steps", "30"], "it takes no --out or --steps"),
    (scrutiny, ["--jobs", "0"], "--jobs must be >= 1, got 0"),
])
def test_a_bad_value_is_one_error_line(module, argv, message, capsys, monkeypatch):
    monkeypatch.setattr(module, "sarkar_embedding" if module is scrutiny else "run_comparison",
                        lambda *a, **k: pytest.fail("started work"))
    with pytest.raises(SystemExit) as e:
        module.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and ": error: " in err[-1] and message in err[-1]


def test_ctrl_c_in_bench_is_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench, "run_comparison", interrupted)
    out = tmp_path / "x.md"
    assert bench.main(["--preset", "tiny", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("interrupted; nothing written") and not out.exists()


def test_pool_workers_leave_ctrl_c_to_the_parent():
    import signal

    old = signal.getsignal(signal.SIGINT)
    try:
        report.ignore_sigint()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


def test_an_out_anywhere_in_the_example_folder_needs_the_flag(capsys):
    with pytest.raises(SystemExit) as e:
        scrutiny.main(["--out", str(EXAMPLE / "README.md")])
    assert e.value.code == 2 and "pass --update-committed" in capsys.readouterr().err


def test_a_real_ctrl_c_stops_the_worker_processes_with_one_line(tmp_path):
    import os
    import signal
    import time

    def new_group_with_sigint():  # like a terminal's Ctrl-C, the signal goes to the parent and its workers
        os.setsid()
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    out = tmp_path / "results.md"
    proc = subprocess.Popen([sys.executable, str(EXAMPLE / "bench.py"), "--dims", "2", "--jobs", "2",
                             "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=new_group_with_sigint)
    seen = []
    start = time.monotonic()
    for line in proc.stderr:  # wait until a worker reports its first 1000 steps: both are past their start-up
        seen.append(line)
        if "step 1000/" in line or time.monotonic() - start > 120:
            break
    os.killpg(proc.pid, signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == 130
    after = [ln for ln in rest.splitlines() if "step " not in ln]  # a worker's step line may still land
    assert len(after) == 1 and after[0].startswith("interrupted; nothing written"), rest
    assert "Traceback" not in rest and not out.exists()
