"""examples/poincare_vae: a quick run writes where it is told and leaves the committed results/ alone; --out is
required unless --update-committed; bad values are one error line; Ctrl-C is one line and keeps finished runs."""

import importlib.util
import json
import subprocess
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "poincare_vae"

# loaded by path under its own name: another example's run.py is also a top-level "run"
_spec = importlib.util.spec_from_file_location("poincare_vae_run_records", EXAMPLE / "run.py")
run = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(run)


def porcelain() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--", str(EXAMPLE)], cwd=EXAMPLE, capture_output=True,
                          text=True, check=True).stdout


def test_quick_run_into_a_temporary_folder_leaves_the_example_folder_alone(tmp_path, capsys):
    before = porcelain()
    assert run.main(["--out", str(tmp_path), "--quick"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latents.png", "results.json", "results.md"]
    assert "[1] " in capsys.readouterr().err  # a line per finished run on stderr
    assert porcelain() == before


@pytest.mark.parametrize("argv, message", [
    (["--quick"], "--out is required"),
    (["--out", str(EXAMPLE / "results")], "beside the committed record; pass --update-committed"),
    (["--update-committed", "--quick"], "it takes neither --out nor --quick"),
    (["--out", str(EXAMPLE.parents[1] / "README.md")], "exists and is not a folder"),
    (["--out", "x", "--threads", "0"], "--threads must be >= 1, got 0"),
])
def test_a_bad_value_is_one_error_line_before_any_work(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(run, "run_comparison", lambda *a, **k: pytest.fail("started training"))
    with pytest.raises(SystemExit) as e:
        run.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and ": error: " in err[-1] and message in err[-1]


def test_ctrl_c_is_one_line_and_keeps_the_finished_runs(tmp_path, monkeypatch, capsys):
    real = run.run_comparison

    def interrupted(preset, done=None, progress=False):
        def stop_after_one(runs):
            done(runs)
            raise KeyboardInterrupt

        return real(preset, done=stop_after_one, progress=progress)

    monkeypatch.setattr(run, "run_comparison", interrupted)
    assert run.main(["--out", str(tmp_path), "--quick"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("interrupted; the finished runs' scores are in") and "Traceback" not in "\n".join(err)
    assert len(json.loads((tmp_path / "runs.partial.json").read_text())) == 1
    assert not (tmp_path / "results.md").exists()
