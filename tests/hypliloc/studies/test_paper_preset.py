"""examples/hypliloc/studies/paper_preset.py: run specs, configurations, a two-run study on the tiny city, resume,
errors."""

import json
import re

import pytest

from tests.hypliloc.studies.scripts import load_study

FAST = ["--override", "batch_size=2", "num_workers=0", "eval_batch_size=4", "processes=1"]


@pytest.fixture(scope="module")
def module():
    return load_study("paper_preset")


@pytest.fixture(scope="module")
def study(module, tmp_path_factory):
    root = tmp_path_factory.mktemp("paperpreset")
    argv = ["--data", str(root / "sim"), "--sim-preset", "tiny", "--out", str(root / "runs"),
            "--runs", "tiny:1", "tiny:2", *FAST]
    assert module.main(argv) == 0
    return root, argv


@pytest.mark.parametrize("spec", ["paper", "paper:0", "paper:x", "big:3", ":2", "tiny:-1"])
def test_a_bad_spec_is_refused_by_name(module, spec, capsys):
    with pytest.raises(SystemExit) as e:
        module.main(["--runs", spec, "--dry-run"])
    assert e.value.code == 2
    assert repr(spec) in capsys.readouterr().err


def test_the_paper_runs_use_the_paper_network_with_the_demos_recipe(module):
    from hypliloc.config import get_preset

    tiny = get_preset("tiny")
    paper = module.run_config("paper", 4)
    assert (paper.model, paper.model_overrides, paper.epochs, paper.eval_every) == ("paper", {"fusion_layout": "paper"}, 4, 1)
    # everything else is the demo's recipe
    for field in ("batch_size", "lr", "schedule", "amp", "processes", "sq_init", "weight_decay", "preprocess"):
        assert getattr(paper, field) == getattr(tiny, field), field
    assert module.run_config("paper-published", 2).model_overrides == {"fusion_layout": "published"}
    assert module.run_config("tiny", 11).model_overrides == tiny.model_overrides


def test_override_may_not_set_what_the_specs_set(module, capsys):
    with pytest.raises(SystemExit) as e:
        module.main(["--runs", "tiny:1", "--override", "epochs=3", "--dry-run"])
    assert e.value.code == 2 and "epochs" in capsys.readouterr().err


def test_every_run_is_trained_evaluated_and_reported(study):
    root, _ = study
    out = root / "runs"
    text = (out / "results.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"tiny-e1", "tiny-e2"}
    for name, epochs in (("tiny-e1", 1), ("tiny-e2", 2)):
        metrics = json.loads((out / name / "eval" / "metrics.json").read_text())
        # the table row carries the run's own test numbers
        row = re.search(rf"\| `{name}` \| [\d.]+ M \| {epochs} \| (\d+) \| ([\d.]+) \| ([\d.]+) \|", text)
        assert row, text
        assert int(row.group(1)) == metrics["epoch"]
        assert float(row.group(2)) == pytest.approx(metrics["mean"]["t_mean"], abs=0.006)
        # one validation cell per epoch, three heads each
        curve = re.search(rf"^\| `{name}` \| (.*) \|$", text.split("per epoch and head")[1], re.M)
        assert curve and len(curve.group(1).split(" | ")) == epochs
        assert all(len(cell.split(" / ")) == 3 for cell in curve.group(1).split(" | "))
    assert (out / "rotation-curves.png").stat().st_size > 0


def test_a_second_call_trains_nothing(module, study, capsys):
    root, argv = study
    before = {p: p.stat().st_mtime for p in (root / "runs").rglob("metrics.json")}
    assert module.main(argv) == 0
    assert "0 runs to do" in capsys.readouterr().out
    assert before == {p: p.stat().st_mtime for p in (root / "runs").rglob("metrics.json")}


def test_a_run_directory_of_another_configuration_is_refused(module, study, capsys):
    root, argv = study
    changed = [a if a != "batch_size=2" else "batch_size=4" for a in argv]
    with pytest.raises(SystemExit) as e:
        module.main(changed + ["--dry-run"])
    assert e.value.code == 2 and "another configuration" in capsys.readouterr().err


def test_the_paper_recipe_is_the_paper_training_preset(module):
    from hypliloc.config import get_preset

    paper = get_preset("paper")
    config = module.run_config("paper-published", 3, recipe="paper")
    assert (config.model, config.model_overrides, config.epochs, config.eval_every) == (
        "paper", {"fusion_layout": "published"}, 3, 1)
    for field in ("batch_size", "lr", "weight_decay", "schedule", "step_size", "gamma", "sx_init", "sq_init",
                  "processes", "num_workers", "threads", "amp", "preprocess"):
        assert getattr(config, field) == getattr(paper, field), field
    assert module.run_name("paper", 3, "paper") == "paper-paper-recipe-e3" and module.run_name("tiny", 2) == "tiny-e2"


def test_records_let_a_study_continue_where_its_runs_are_gone(module, study, tmp_path, monkeypatch, capsys):
    root, argv = study
    record = tmp_path / "records"
    assert module.main([*argv, "--record", str(record)]) == 0  # finished runs are recorded without training
    assert sorted(p.name for p in record.iterdir()) == ["tiny-e1", "tiny-e2"]
    assert {p.name for p in (record / "tiny-e2").iterdir()} == {
        "metrics.json", "run.json", "epochs.csv", "config.toml", "timing.json"}
    before = (root / "runs" / "results.md").read_text()

    def no_training(*a, **k):
        raise AssertionError("a recorded run was trained again")

    monkeypatch.setattr(module, "timed_run", no_training)
    empty = [*argv[: argv.index("--out") + 1], str(tmp_path / "empty"), *argv[argv.index("--out") + 2:]]
    capsys.readouterr()
    assert module.main([*empty, "--record", str(record)]) == 0
    assert "0 runs to do" in capsys.readouterr().out
    again = (tmp_path / "empty" / "results.md").read_text()
    rows = lambda text: [line for line in text.splitlines() if line.startswith("| `tiny-e")]  # noqa: E731
    assert rows(again) == rows(before)  # the report read from the records is the runs' own


def test_a_record_of_another_configuration_is_refused_naming_the_field(module, study, tmp_path, capsys):
    root, argv = study
    record = tmp_path / "records"
    assert module.main([*argv, "--record", str(record)]) == 0
    with pytest.raises(SystemExit) as e:
        module.main([*argv, "--record", str(record), "--override", "lr=0.5", "--dry-run"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "record of another configuration" in err and "lr" in err and str(record / "tiny-e1") in err
