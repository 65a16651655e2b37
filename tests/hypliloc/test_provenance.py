"""hypliloc.provenance's command: run.json records the command line as typed (``sys.orig_argv``), so a run started
with ``python -m MODULE`` records ``-m MODULE``, not the module's file path that ``sys.argv[0]`` holds."""

import json
import subprocess
import sys
import textwrap

from hypliloc import provenance


def test_a_module_run_with_dash_m_records_the_module_not_its_file(tmp_path):
    (tmp_path / "probe_study.py").write_text(textwrap.dedent("""
        import json, sys
        from hypliloc.provenance import typed_command
        print(json.dumps({"typed": typed_command(), "argv": sys.argv}))
    """))
    out = subprocess.run([sys.executable, "-m", "probe_study", "--out", "docs/runs/x", "seed=1"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    got = json.loads(out)
    assert got["typed"] == [sys.executable, "-m", "probe_study", "--out", "docs/runs/x", "seed=1"]
    assert got["argv"][0] == str(tmp_path / "probe_study.py")  # what was recorded before: a path of this machine


def test_a_script_run_by_its_path_records_that_path_as_typed(tmp_path):
    (tmp_path / "probe_script.py").write_text("import json\nfrom hypliloc.provenance import typed_command\n"
                                               "print(json.dumps(typed_command()))\n")
    out = subprocess.run([sys.executable, "-X", "utf8", "probe_script.py", "a b"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert json.loads(out) == [sys.executable, "-X", "utf8", "probe_script.py", "a b"]


def test_run_record_defaults_to_the_typed_command_and_keeps_a_given_one(monkeypatch):
    monkeypatch.setattr(sys, "orig_argv", ["python", "-m", "examples.hypliloc.studies.ablation", "--record", "r"])
    monkeypatch.setattr(sys, "argv", ["/somewhere/examples/hypliloc/studies/ablation.py", "--record", "r"])
    assert provenance.run_record(None, "cpu", None, {})["command"] == [
        "python", "-m", "examples.hypliloc.studies.ablation", "--record", "r"]
    assert provenance.run_record(("hypliloc", "train"), "cpu", None, {})["command"] == ["hypliloc", "train"]


def test_an_interpreter_without_orig_argv_falls_back_to_argv(monkeypatch):
    monkeypatch.setattr(sys, "orig_argv", [])
    monkeypatch.setattr(sys, "argv", ["prog", "x"])
    assert provenance.typed_command() == ["prog", "x"]


def test_the_resume_hint_gives_the_command_as_typed(monkeypatch, tmp_path):
    """With no command passed, the Ctrl-C hint is the command line as typed (``python -m MODULE ...``), not
    ``sys.argv``, whose first entry under ``-m`` is the module's file path."""
    from hypliloc import rundir

    monkeypatch.setattr(sys, "orig_argv", ["python", "-m", "hypliloc", "train", "--out", "o"])
    monkeypatch.setattr(sys, "argv", ["/somewhere/hypliloc/__main__.py", "train", "--out", "o"])
    hint = rundir.resume_hint(None, tmp_path / "last.pt", 0, 3, 7)
    assert hint.endswith("resume with: python -m hypliloc train --out o --resume")
