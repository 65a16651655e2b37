"""examples/wordnet: results.json records, the table beside the paper's numbers, the picture, and run.py end to end
on the fixture database."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from wordnet_fixture import SYNSETS, brute_force_closure

from wordnet_embed.closure import Hierarchy
from wordnet_embed.report import PAPER, direct_hypernyms, load_records, markdown_table, record_key, save_records, upsert

pytest.importorskip("nltk")

# examples/wordnet/run.py, loaded by path under its own name: another example's run.py is also a top-level "run"
_SPEC = importlib.util.spec_from_file_location(
    "wordnet_run", Path(__file__).resolve().parents[3] / "examples" / "wordnet" / "run.py")
run = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(run)

ISSUE_KEYS = {"data", "dim", "impl", "dtype", "seed", "mean_rank", "map", "seconds", "max_radius"}


def _rec(**kw):
    base = {"data": "nouns", "dim": 5, "impl": "hypgeo", "variant": "paper", "dtype": "float32", "seed": 0,
            "mean_rank": 5.0, "map": 0.8, "seconds": 10.0, "max_radius": 9.0, "epochs": 3, "complete": True}
    return {**base, **kw}


def test_direct_hypernyms_are_the_hierarchy_links():
    h = Hierarchy.from_pairs("fixture", brute_force_closure(SYNSETS))
    links = {(h.names[a], h.names[b]) for a, b in direct_hypernyms(h)}
    assert links == {(name, p) for name, _, hypers, insts in SYNSETS for p in hypers + insts}


def test_table_rows_means_and_paper_numbers():
    records = [_rec(seed=0, map=0.8), _rec(seed=1, map=0.9), _rec(impl="euclidean", map=0.1),
               _rec(data="mammals", dim=2, impl="geoopt", complete=False)]
    table = markdown_table(records)
    lines = [ln for ln in table.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    assert len(lines) == 3
    assert lines[0].startswith("| mammals | 2 | geoopt |") and "(partial)" in lines[0] and "| - |" in lines[0]
    assert "0.850 ± 0.071" in lines[1] and f"{PAPER[('nouns', 5, 'poincare')][0]} / 0.823" in lines[1]
    assert "euclidean (paper)" in lines[2] and "3542.3 / 0.024" in lines[2]


def test_upsert_replaces_the_same_run_only():
    records = upsert([_rec(seed=0), _rec(seed=1)], _rec(seed=1, map=0.5))
    assert sorted((r["seed"], r["map"]) for r in records) == [(0, 0.8), (1, 0.5)]
    assert len({record_key(r) for r in records}) == 2


def _cli(tmp_path, root, *extra):
    out = tmp_path / "out"
    return run.main(["mammals", "--wordnet-dir", str(root), "--workdir", str(tmp_path / "work"),
                     "--results", str(out / "results.json"), "--table", str(out / "results.md"),
                     "--picture", str(out / "mammals_2d.png"), "--dims", "2", "--seeds", "0", "--epochs", "3",
                     "--rows", "hypgeo/paper/float32", "geoopt/paper/float32", "euclidean/tuned/float32",
                     "--checkpoint-every", "1", *extra]), out


def test_mammal_grid_writes_records_table_and_picture_and_resumes(tmp_path, wordnet_dir):
    code, out = _cli(tmp_path, wordnet_dir)
    assert code == 0
    records = json.loads((out / "results.json").read_text())
    assert len(records) == 3 and all(ISSUE_KEYS <= set(r) for r in records)
    assert {(r["impl"], r["variant"]) for r in records} == {("hypgeo", "paper"), ("geoopt", "paper"),
                                                            ("euclidean", "tuned")}
    assert all(r["data"] == "mammals" and r["complete"] and r["epochs"] == 3 and r["nodes"] == 9 for r in records)
    assert all(np.isfinite([r["mean_rank"], r["map"], r["max_radius"]]).all() for r in records)
    assert (out / "results.md").read_text().count("| mammals | 2 |") == 3
    assert (out / "mammals_2d.png").stat().st_size > 10_000
    # A second call finds every run done and trains nothing (the checkpoints would otherwise need --resume).
    assert _cli(tmp_path, wordnet_dir)[0] == 0
    # A larger budget continues from the checkpoints only with --resume.
    with pytest.raises(SystemExit, match="pass --resume"):
        _cli(tmp_path, wordnet_dir, "--epochs", "4")
    assert _cli(tmp_path, wordnet_dir, "--epochs", "4", "--resume")[0] == 0
    # The 4-epoch runs are records of their own beside the 3-epoch ones, and rows of their own in the table.
    records = json.loads((out / "results.json").read_text())
    assert sorted(r["epochs"] for r in records) == [3, 3, 3, 4, 4, 4]
    rows = [ln for ln in (out / "results.md").read_text().splitlines() if ln.startswith("| mammals | 2 |")]
    assert len(rows) == 6 and all("| 1 |" in ln for ln in rows)  # one seed each: nothing averaged across budgets
    assert sum("[epochs planned 4]" in ln for ln in rows) == 3 and sum("[epochs planned 3]" in ln for ln in rows) == 3


def test_missing_database_exits_with_the_install_hint(tmp_path, capsys):
    code, _ = _cli(tmp_path, tmp_path / "nowhere")
    assert code == 2
    assert "apt-get install wordnet-base" in capsys.readouterr().err


def test_cli_rejects_bad_rows(tmp_path, wordnet_dir):
    with pytest.raises(SystemExit):
        run.main(["mammals", "--rows", "hypgeo/tuned/float32", "--wordnet-dir", str(wordnet_dir)])


def _nouns(tmp_path, root, out_name, *extra):
    out = tmp_path / out_name
    return run.main(["nouns", "--dim", "2", "--wordnet-dir", str(root), "--workdir", str(tmp_path / out_name / "work"),
                     "--results", str(out / "results.json"), "--table", str(out / "results.md"),
                     "--picture", str(out / "mammals_2d.png"), "--seeds", "0", "--epochs", "3",
                     "--rows", "hypgeo/paper/float32", "--checkpoint-every", "1", *extra]), out


def test_nouns_in_stages_is_recorded_as_partial_and_ends_as_the_uninterrupted_run(tmp_path, wordnet_dir):
    code, whole = _nouns(tmp_path, wordnet_dir, "whole")
    assert code == 0
    for epochs in (1, 2, 3):
        assert _nouns(tmp_path, wordnet_dir, "staged", "--stop-after", "1", "--resume")[0] == 0
        (rec,) = json.loads((tmp_path / "staged" / "results.json").read_text())
        assert (rec["data"], rec["epochs"], rec["epochs_planned"], rec["complete"]) == ("nouns", epochs, 3, epochs == 3)
        assert ("(partial)" in (tmp_path / "staged" / "results.md").read_text()) == (epochs < 3)
    (done,) = json.loads((whole / "results.json").read_text())
    for key in ("mean_rank", "map", "max_radius", "final_loss"):
        assert rec[key] == done[key], key
    # Complete: a fourth call trains nothing and leaves the record as it was.
    assert _nouns(tmp_path, wordnet_dir, "staged", "--stop-after", "1", "--resume")[0] == 0
    assert json.loads((tmp_path / "staged" / "results.json").read_text()) == [rec]


def test_nouns_needs_a_dimension(wordnet_dir):
    with pytest.raises(SystemExit):
        run.main(["nouns", "--wordnet-dir", str(wordnet_dir)])


def test_grid_keeps_the_records_another_process_wrote_meanwhile(tmp_path, wordnet_dir, monkeypatch):
    real = run.run_one
    other = _rec(data="nouns", dim=10, seed=7)

    def run_one_while_another_grid_records(args, *a, **kw):
        rec = real(args, *a, **kw)
        save_records(args.results, upsert(load_records(args.results), other))  # e.g. a nouns grid in parallel
        return rec

    monkeypatch.setattr(run, "run_one", run_one_while_another_grid_records)
    code, out = _cli(tmp_path, wordnet_dir)
    assert code == 0
    records = json.loads((out / "results.json").read_text())
    assert len(records) == 4 and other in records


_PROFILE_SPEC = importlib.util.spec_from_file_location(
    "wordnet_rank_profile", Path(__file__).resolve().parents[3] / "examples" / "wordnet" / "rank_profile.py")
rank_profile = importlib.util.module_from_spec(_PROFILE_SPEC)
_PROFILE_SPEC.loader.exec_module(rank_profile)


def test_rank_profile_of_every_hyponym_gives_each_run_its_recorded_mean_rank(tmp_path, wordnet_dir, capsys):
    code, out = _cli(tmp_path, wordnet_dir)
    assert code == 0
    recorded = {f"{r['impl']}-{r['variant']}-{r['dtype']}-d{r['dim']}-s{r['seed']}": r
                for r in json.loads((out / "results.json").read_text())}
    capsys.readouterr()
    assert rank_profile.main(["--data", "mammals", "--workdir", str(tmp_path / "work"), "--wordnet-dir",
                              str(wordnet_dir), "--sample", "0"]) == 0
    rows = [line.strip("|").split("|") for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and
            not line.startswith("| checkpoint")]
    assert {r[0].strip() for r in rows} == set(recorded)
    for r in rows:
        rec = recorded[r[0].strip()]
        assert int(r[2]) == rec["pairs"] and float(r[3]) == pytest.approx(rec["mean_rank"], abs=0.05)
        near = r[9].strip()
        assert near == "-" if rec["impl"] == "euclidean" else 0.0 < float(near.rstrip("%")) <= 100.0
        assert float(r[10]) == pytest.approx(rec["max_radius"], abs=0.005)


def test_rank_profile_without_checkpoints_is_one_error_line(tmp_path, wordnet_dir, capsys):
    with pytest.raises(SystemExit) as e:
        rank_profile.main(["--workdir", str(tmp_path), "--wordnet-dir", str(wordnet_dir)])
    assert e.value.code == 2 and "error: no checkpoints in" in capsys.readouterr().err


_RECIPE_SPEC = importlib.util.spec_from_file_location(
    "wordnet_recipe_check", Path(__file__).resolve().parents[3] / "examples" / "wordnet" / "recipe_check.py")
recipe_check = importlib.util.module_from_spec(_RECIPE_SPEC)
_RECIPE_SPEC.loader.exec_module(recipe_check)


def test_released_recipe_is_train_mammals_sh():
    r = recipe_check.RECIPES["released"]
    assert (r.lr, r.epochs, r.negatives, r.burnin, r.batch, r.burnin_lr_factor) == (0.3, 300, 50, 20, 10, 0.1)
    assert recipe_check.RECIPES["preset"] == run.PRESETS["mammals"]


def test_recipe_check_trains_both_budgets_records_them_and_skips_them_on_a_rerun(tmp_path, wordnet_dir, monkeypatch):
    argv = ["--wordnet-dir", str(wordnet_dir), "--dims", "2", "--impls", "hypgeo", "--epochs-scale", "0.02",
            "--json", str(tmp_path / "check.json"), "--table", str(tmp_path / "check.md")]
    assert recipe_check.main(argv) == 0
    records = json.loads((tmp_path / "check.json").read_text())
    assert sorted(r["recipe"] for r in records) == ["preset", "released"]
    for r in records:
        base = recipe_check.RECIPES[r["recipe"]]
        assert r["config"]["epochs"] == max(1, round(base.epochs * 0.02)) and r["config"]["batch"] == base.batch
        assert r["config"]["lr"] == base.lr and r["config"]["impl"] == "hypgeo" and r["config"]["dim"] == 2
        assert 1.0 <= r["mean_rank"] and 0.0 < r["map"] <= 1.0
    table = (tmp_path / "check.md").read_text()
    assert table.count("| hypgeo float32 | 2 | 0 |") == 2

    def no_training(*args, **kwargs):
        raise AssertionError("a recorded run was trained again")

    monkeypatch.setattr(recipe_check, "train", no_training)
    assert recipe_check.main(argv) == 0
    assert json.loads((tmp_path / "check.json").read_text()) == records


def test_recipe_check_bad_arguments_exit_2(tmp_path, capsys):
    for bad in (["--dims", "0"], ["--epochs-scale", "0"], ["--impls", "lorentz"]):
        with pytest.raises(SystemExit) as e:
            recipe_check.main(bad)
        assert e.value.code == 2
    assert "error:" in capsys.readouterr().err
    assert recipe_check.main(["--wordnet-dir", str(tmp_path / "absent"), "--json", str(tmp_path / "c.json")]) == 2
    assert capsys.readouterr().err.startswith("error: ") and not (tmp_path / "c.json").exists()


def test_recipe_check_keeps_the_records_another_call_wrote_meanwhile(tmp_path, wordnet_dir):
    common = ["--wordnet-dir", str(wordnet_dir), "--dims", "2", "--recipes", "preset", "--epochs-scale", "0.02",
              "--json", str(tmp_path / "check.json"), "--table", str(tmp_path / "check.md")]
    real_train = recipe_check.train

    def train_and_let_the_other_call_finish(*args, **kwargs):
        recipe_check.train = real_train
        assert recipe_check.main(common + ["--impls", "geoopt"]) == 0
        return real_train(*args, **kwargs)

    recipe_check.train = train_and_let_the_other_call_finish
    try:
        assert recipe_check.main(common + ["--impls", "hypgeo"]) == 0
    finally:
        recipe_check.train = real_train
    records = json.loads((tmp_path / "check.json").read_text())
    assert sorted(r["config"]["impl"] for r in records) == ["geoopt", "hypgeo"]
    assert "geoopt float32" in (tmp_path / "check.md").read_text()


@pytest.mark.parametrize("impl", ["hypgeo", "euclidean"])
def test_rank_profile_names_a_hub_thrown_far_out_as_the_costliest_hypernym(impl):
    # A star: hub 0 is the hypernym of leaves 1..6, leaf k also has its own parent 6 + k. Well placed, the hub sits
    # at the centre; thrown out past every leaf, it is ranked last by each of its hyponyms.
    pairs = [(k, 0) for k in range(1, 7)] + [(k, 6 + k) for k in range(1, 7)]
    h = Hierarchy.from_pairs("star", [(f"s{a}", f"s{b}") for a, b in pairs])
    hub = h.index["s0"]
    angle = torch.linspace(0, 6.0, 13, dtype=torch.float64)
    points = 0.5 * torch.stack([angle.cos(), angle.sin()], dim=1)
    for k in range(1, 7):  # each leaf next to its own parent
        points[h.index[f"s{6 + k}"]] = 0.9 * points[h.index[f"s{k}"]]
    points[hub] = torch.tensor([0.0, 0.0])
    good = rank_profile.profile(points, run.TrainConfig(impl=impl), h, None)
    points[hub] = torch.tensor([0.0, -0.95])
    bad = rank_profile.profile(points, run.TrainConfig(impl=impl), h, None)
    assert bad["costliest"]["name"] == "s0" and bad["costliest"]["pairs"] == 6
    assert bad["costliest"]["share"] > good["costliest"]["share"] and bad["mean"] > good["mean"]
    radius = float(torch.linalg.vector_norm(points[hub])) if impl == "euclidean" else float(
        rank_profile.poincare.dist0(points[hub]))
    assert bad["costliest"]["radius"] == pytest.approx(radius)


def test_rank_profile_radii_of_named_nodes_and_an_unknown_name(tmp_path, wordnet_dir, capsys):
    code, out = _cli(tmp_path, wordnet_dir)
    assert code == 0
    capsys.readouterr()
    argv = ["--data", "mammals", "--workdir", str(tmp_path / "work"), "--wordnet-dir", str(wordnet_dir)]
    hierarchy = run.load_closure("mammals", wordnet_dir)
    name = hierarchy.names[0]
    assert rank_profile.main(argv + ["--radii", name]) == 0
    lines = capsys.readouterr().out.split(f"| checkpoint | epochs | {name} |")[1].strip().splitlines()[1:]
    checkpoints = sorted((tmp_path / "work" / "mammals").glob("*.pt"))
    assert len(lines) == len(checkpoints)
    for line, path in zip(lines, checkpoints):
        state = torch.load(path, weights_only=True)
        x = state["points"][0].double()
        want = float(torch.linalg.vector_norm(x)) if state["config"]["impl"] == "euclidean" else float(
            rank_profile.poincare.dist0(x))
        assert line.startswith(f"| {path.stem} | {state['epoch']} |") and float(line.split("|")[3]) == pytest.approx(
            want, abs=0.005)
    with pytest.raises(SystemExit) as e:
        rank_profile.main(argv + ["--radii", "unicorn.n.01"])
    assert e.value.code == 2 and "unicorn.n.01" in capsys.readouterr().err


def test_recipe_check_seed_summary_is_welch_on_the_records():
    def rec(recipe, seed, rank, ap):
        config = {"impl": "hypgeo", "dim": 5, "seed": seed, "epochs": recipe_check.RECIPES[recipe].epochs}
        return {"recipe": recipe, "config": config, "mean_rank": rank, "map": ap}

    records = [rec("preset", 0, 1.4, 0.95), rec("preset", 1, 1.5, 0.96), rec("preset", 2, 1.45, 0.955),
               rec("released", 0, 1.2, 0.94), rec("released", 1, 1.22, 0.94)]
    line = recipe_check.seed_summary(records).strip().splitlines()[-1]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[:2] == ["hypgeo float32", "5"] and cells[2] == "3 / 2"
    want = recipe_check.significance.welch((1.45, 0.05, 3), (1.21, float(np.std([1.2, 1.22], ddof=1)), 2))[2]
    assert float(cells[5]) == pytest.approx(want, rel=1e-2)
    assert float(cells[8]) == pytest.approx(recipe_check.significance.welch((0.955, 0.005, 3), (0.94, 0.0, 2))[2],
                                            rel=1e-2)  # the released MAPs are equal: the preset's spread alone
    assert recipe_check.seed_summary(records[:4]) == ""  # one released seed: no test
