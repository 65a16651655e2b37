"""examples/hypliloc/studies/hyperbolic_branch.py on the tiny city: runs, resumes without retraining, tables, Welch
tests, errors."""

import json
import re

import pytest

from tests.hypliloc.studies.scripts import load_study

FAST = ["--override", "batch_size=2", "num_workers=0", "eval_batch_size=4", "processes=1", "eval_every=1"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("hypbranch")
    argv = ["--data", str(root / "sim"), "--sim-preset", "tiny", "--out", str(root / "runs"), "--seeds", "2",
            "--epochs", "1", "--variants", "paper", "raw_learnable_c", *FAST]
    module = load_study("hyperbolic_branch")
    assert module.main(argv) == 0
    return module, root, argv


def test_every_run_is_trained_evaluated_and_reported(study):
    _, root, _ = study
    out = root / "runs"
    text = (out / "results.md").read_text()
    for variant in ("paper", "raw_learnable_c"):
        for seed in (0, 1):
            assert (out / variant / f"seed{seed}" / "eval" / "metrics.json").is_file()
        assert re.search(rf"\| `{variant}` \| 2/2 \| [\d.]+ ± [\d.]+ \|", text), text
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"paper", "raw_learnable_c"} and set(summary["paper"]["seeds"]) == {"0", "1"}
    assert summary["paper"]["failed"] == {}
    # the learnt curvature: one per fusion block, read from best.pt, moved from its start (0.1)
    cs = summary["raw_learnable_c"]["seeds"]["0"]["c"]
    assert len(cs) == 2 and all(c > 0 and c != pytest.approx(0.1, rel=1e-6) for c in cs)
    assert summary["paper"]["seeds"]["0"]["c"] == []
    # the Welch lines recompute from the table's own numbers
    row = re.search(r"\| paper -> raw_learnable_c \| t_mean \| ([\d.]+) ± ([\d.]+) \| ([\d.]+) ± ([\d.]+) \| "
                    r"(-?[\d.]+) \| ([\d.]+) \| ([\d.]+) \|", text)
    assert row, text
    m1, s1, m2, s2, t = (float(row.group(i)) for i in range(1, 6))
    assert t == pytest.approx((m1 - m2) / ((s1 ** 2 + s2 ** 2) / 2) ** 0.5, abs=0.02 + 0.01 * abs(t))


def test_a_second_call_trains_nothing(study, capsys):
    module, root, argv = study
    before = {p: p.stat().st_mtime for p in (root / "runs").rglob("metrics.json")}
    assert module.main(argv) == 0
    assert "0 runs to do" in capsys.readouterr().out
    assert before == {p: p.stat().st_mtime for p in (root / "runs").rglob("metrics.json")}


def test_a_diverged_run_is_recorded_reported_and_not_retried(study, monkeypatch, tmp_path, capsys):
    module, root, argv = study
    import hypliloc.study
    from hypliloc.train import NonFiniteLossError

    calls = []

    def diverge(config, cache, directory, **kw):
        calls.append(directory)
        raise RuntimeError("training process 0 of 2 failed: NonFiniteLossError: loss is nan at epoch 1")

    monkeypatch.setattr(hypliloc.study, "train_and_evaluate", diverge)
    out = tmp_path / "runs"
    args = [*argv, "--out", str(out), "--seeds", "1", "--variants", "paper", "none"]
    assert module.main(args) == 0
    assert len(calls) == 2 and (out / "none" / "seed0" / "failed.json").is_file()
    assert "| `none` | 0/1 | not yet run | not yet run | not yet run | not yet run | not yet run; diverged: seed 0 |" \
        in (out / "results.md").read_text()
    assert module.main(args) == 0 and len(calls) == 2  # not retried
    monkeypatch.setattr(hypliloc.study, "train_and_evaluate",
                        lambda *a, **k: (_ for _ in ()).throw(RuntimeError("disk full")))
    (out / "paper" / "seed0" / "failed.json").unlink()
    with pytest.raises(RuntimeError, match="disk full"):  # any other error stops the study
        module.main(args)
    assert NonFiniteLossError  # the error type the study records, besides its re-raise from a training process


def test_a_run_of_another_configuration_is_refused(study):
    module, root, argv = study
    changed = [a if a != "batch_size=2" else "batch_size=4" for a in argv]
    with pytest.raises(ValueError, match="another configuration"):
        module.main(changed)


@pytest.mark.parametrize("extra, message", [
    (["--override", "seed=3"], r"may not set \['seed'\]"),
    (["--override", "lr=-1"], "lr"),
    (["--seeds", "0"], "must be >= 1"),
    (["--sim-preset", "moon"], "--sim-preset 'moon'"),
    (["--cache", "/nonexistent/cache"], "--cache /nonexistent/cache: not a preprocessing cache"),
])
def test_bad_arguments_give_one_error_line(tmp_path, capsys, extra, message):
    module = load_study("hyperbolic_branch")
    with pytest.raises(SystemExit) as e:
        module.main(["--out", str(tmp_path), "--dry-run", *extra])
    assert e.value.code == 2
    assert re.search(message, capsys.readouterr().err)


@pytest.mark.parametrize("form", ["isp_c", "log_c"])
def test_learnt_curvatures_reads_the_current_and_the_earlier_parametrisation(tmp_path, form):
    """``softplus(isp_c)`` of each block's curvature, or ``exp(log_c)`` in a checkpoint of the earlier form; one value
    per fusion block (not one per sub-layer sharing it), in block order; none for a fixed curvature."""
    import torch

    from hypliloc.checkpoint import FORMAT
    from hypliloc.model import build_model

    module = load_study("hyperbolic_branch")
    model = build_model("tiny", hyperbolic="geodesic", learnable_curvature=True, fusion_blocks=3)
    wanted = [0.05, 0.3, 2.0]
    state = {}
    for key, value in model.state_dict().items():
        if key.endswith("curvature.isp_c"):
            c = torch.tensor(wanted[int(key.split(".")[1])], dtype=torch.float64)
            key, value = (key, c + torch.log(-torch.expm1(-c))) if form == "isp_c" else (key[:-5] + "log_c", c.log())
        state[key] = value
    torch.save({"format": FORMAT, "model": state}, tmp_path / "best.pt")
    assert module.learnt_curvatures(tmp_path / "best.pt") == pytest.approx(wanted, rel=1e-12)
    torch.save({"format": FORMAT, "model": build_model("tiny").state_dict()}, tmp_path / "fixed.pt")
    assert module.learnt_curvatures(tmp_path / "fixed.pt") == []


def test_the_recipe_is_the_committed_toml_file():
    module = load_study("hyperbolic_branch")
    assert module.RECIPE_FILE.name == "hyperbolic_branch.toml" and module.RECIPE_FILE.is_file()
    recipe = module.load_recipe(module.RECIPE_FILE)
    assert recipe == module.RECIPE and module.VARIANTS == recipe["variants"]
    assert (module.TRAIN_PRESET, module.DEFAULT_EPOCHS, module.DEFAULT_SEEDS) == (
        recipe["preset"], recipe["epochs"], recipe["seeds"])
    assert list(module.VARIANTS)[0] == "paper" and module.VARIANTS["paper"] == {}  # the file's order, paper first
    config = module.run_config("none", 1, 2)
    assert (config.seed, config.epochs) == (1, 2)
    assert config.model_overrides["hyperbolic_branch"] is False


@pytest.mark.parametrize("edit, message", [
    (("hyperbolic = \"geodesic\"", "hyperbolc = \"geodesic\""), "[variants.geodesic] has no field hyperbolc"),
    (("[variants.paper]\n", "[variants]\npaper = 1\n"), "variants.paper must be a table of ModelConfig fields, got 1"),
    (("seeds = 3", "seeds = 0"), "seeds must be >= 1, got 0"),
    (("preset = \"tiny\"", "preset = 1"), "preset must be a string, got 1"),
])
def test_a_bad_recipe_is_refused_naming_the_file_and_value(tmp_path, edit, message):
    module = load_study("hyperbolic_branch")
    text = module.RECIPE_FILE.read_text()
    old, new = edit
    assert old in text
    path = tmp_path / "recipe.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ValueError) as err:
        module.load_recipe(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_a_recipe_without_forms_is_refused(tmp_path):
    module = load_study("hyperbolic_branch")
    path = tmp_path / "recipe.toml"
    path.write_text('preset = "tiny"\nepochs = 8\nseeds = 3\n[variants]\n')
    with pytest.raises(ValueError, match="names no form"):
        module.load_recipe(path)
