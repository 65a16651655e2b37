"""examples/hypliloc/studies/ablation.py: its recipe file, the table formatting on known numbers, the variant
bookkeeping, and a smoke run of the study on the simulator's tiny city (one epoch, two rows, one seed) with its resume and refusal paths; its records
(``--record``: written per run, a recorded run skipped on an empty ``--out``, a record of another configuration
refused), the docs tables from the records (``--docs``) and the check that ties such tables to the records."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hypliloc.sim.simulator import SimConfig
from hypliloc.model.config import ABLATIONS
from tests.hypliloc.studies.scripts import load_study

FAST = {"batch_size": 2, "num_workers": 0, "eval_batch_size": 4}


@pytest.fixture(scope="module")
def ablation():
    return load_study("ablation")


def test_the_recipe_is_the_committed_toml_file_arrays_as_tuples(ablation):
    assert ablation.RECIPE_FILE.parent.name == "recipes" and ablation.RECIPE_FILE.suffix == ".toml"
    recipe = ablation.load_recipe(ablation.RECIPE_FILE)
    assert recipe == ablation.RECIPE
    assert (ablation.STUDY_TRAINING, ablation.STUDY_PREPROCESS) == (recipe["training"], recipe["preprocess"])
    assert (ablation.STUDY_MODEL, ablation.STUDY_CITY) == (recipe["model"], recipe["city"])
    assert (ablation.TRAIN_PRESET, ablation.DEFAULT_EPOCHS, ablation.DEFAULT_SEEDS) == (
        recipe["preset"], recipe["epochs"], recipe["seeds"])
    # TOML arrays come back as the tuples ModelConfig and SimConfig hold
    assert type(recipe["model"]["sa_neighbours"]) is tuple and type(recipe["city"]["runs"]) is tuple
    assert ablation._tiny_model().sa_neighbours == recipe["model"]["sa_neighbours"]


@pytest.mark.parametrize("edit, message", [
    (("seeds = 3", "seeds = 3\nextra = 1"), "missing: none, unknown: extra"),
    (("epochs = 8\n", ""), "missing: epochs, unknown: none"),
    (("seeds = 3", 'seeds = "3"'), "seeds must be an integer, got '3'"),
    (("epochs = 8", "epochs = 0"), "epochs must be >= 1, got 0"),
    (("epochs = 8", "epochs = true"), "epochs must be an integer, got True"),
    (("batch_size = 16", "batch_sise = 16"), "[training] has no field batch_sise"),
    (('sampling = "fps"', 'samplin = "fps"'), "[model] has no field samplin"),
    (("[city]", "[cities]"), "missing: city, unknown: cities"),
    (("preset = ", "preset = = "), "not a TOML file"),
])
def test_a_bad_recipe_is_refused_naming_the_file_and_value(ablation, tmp_path, edit, message):
    text = ablation.RECIPE_FILE.read_text()
    old, new = edit
    assert old in text
    path = tmp_path / "recipe.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ValueError) as err:
        ablation.load_recipe(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_tables_cover_the_ablations_and_share_equal_networks(ablation):
    variants = [r.variant for rows in ablation.TABLES.values() for r in rows]
    assert set(variants) <= set(ABLATIONS)
    assert len(ablation.TABLES["table3"]) == 7 and len(ablation.TABLES["table4"]) == 5
    assert len(ablation.TABLES["table5"]) == 7
    # the paper's own shared rows are one network here too
    assert {ablation.canonical_variant(v) for v in ("+metric", "metric_free", "3d+sph")} == {"+metric"}
    assert ablation.canonical_variant("metric_none") == "+fusion"
    assert ablation.canonical_variant("3d") == "+ga"
    assert ablation.canonical_variant("metric_symmetric") == "metric_symmetric"
    assert len({ablation.canonical_variant(v) for v in variants}) == 15
    # BEV rows read the spherical + BEV cache, the others the spherical one
    assert ablation.variant_config("3d+bev", 0, 2).preprocess == {"projection": "sph+bev", "rotation_frame": "world"}
    assert ablation.variant_config("base", 1, 2).preprocess == {"projection": "sph", "rotation_frame": "world"}
    assert ablation.variant_config("base", 1, 2).seed == 1


def test_bad_selection_is_refused(ablation):
    with pytest.raises(ValueError, match="table9"):
        ablation.select_variants(["table9"], None)
    with pytest.raises(ValueError, match="bev"):
        ablation.select_variants(["table3"], ["bev"])  # a Table 5 row asked of Table 3
    with pytest.raises(ValueError, match="nonsense"):
        ablation.variant_overrides("nonsense")
    with pytest.raises(ValueError, match="epochs"):
        ablation.variant_config("base", 0, 0)
    assert ablation.select_variants(["table5", "table3"], ["base", "bev"]) == ["bev", "base"]


def test_table_markdown_on_known_numbers(ablation):
    def metrics(t):
        return {"mean": {"t_mean": t, "t_median": t / 2, "r_mean": 10 * t, "r_median": 5 * t},
                "baseline": {"t_mean": 100.0, "t_median": 90.0, "r_mean": 80.0, "r_median": 70.0}}

    results = {"base": {0: metrics(1.0), 1: metrics(3.0)}, "+metric": {0: metrics(2.0)}}
    text = ablation.table_markdown("table3", results, [0, 1], "CMD")
    rows = [line for line in text.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == 7
    assert rows[0].startswith("| base model | `base` | 9.78 / 1.99 | 2.00 ± 1.41 | 1.00 ± 0.71 | 20.00 ± 14.14")
    assert "| 2/2 | 100.00 ± 0.00 / 80.00 ± 0.00 |" in rows[0]
    assert "| 5.82 / 0.97 | 2.00 | 1.00 | 20.00 | 10.00 | 1/2 |" in rows[4]
    assert rows[1].count("not yet run") == 4 and "| 0/2 | - |" in rows[1]
    assert "`CMD`" in text
    # Table 4's "w/o M" is the +fusion network, and says so
    assert "(run of `+fusion`)" in ablation.table_markdown("table4", results, [0], "CMD")


def test_outlier_markdown_on_known_numbers(ablation):
    def metrics(t, kept_at_1m):
        rows = [{"threshold": thr, "t_mean": t, "r_mean": t / 10, "remaining": 1.0}
                for thr in (None, 25.0, 10.0, 7.0, 5.0, 3.0)]
        rows.append({"threshold": 1.0, "t_mean": t if kept_at_1m else None, "r_mean": t / 10 if kept_at_1m else None,
                     "remaining": 0.5 if kept_at_1m else 0.0})
        return {"outlier_filter": {"rows": rows}}

    text = ablation.outlier_markdown({0: metrics(10.0, True), 1: metrics(20.0, False)}, [0, 1], "CMD")
    lines = text.splitlines()
    assert "| none | 5.82 / 0.97 | 100.0 | 15.00 ± 7.07 | 1.50 ± 0.71 | 100.0 ± 0.0 |" in lines
    assert "| 1 | 4.57 / 0.66 | 72.4 | 10.00 (1 seed(s): no pose left) | 1.00 | 25.0 ± 35.4 |" in lines
    with pytest.raises(ValueError, match="threshold 1.0"):
        ablation.outlier_markdown({0: {"outlier_filter": {"rows": metrics(1.0, True)["outlier_filter"]["rows"][:-1]}}},
                                  [0], "CMD")


def test_study_smoke_resume_and_refusal(ablation, tmp_path, capsys):
    out, data = tmp_path / "abl", tmp_path / "sim"
    kw = dict(tables=["table3"], variants=["base", "+ga"], seeds=1, epochs=1, sim_config=SimConfig.tiny(),
              overrides=FAST, workers=1)
    summary = ablation.run_study(out, data, **kw)
    table = (out / "table3.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [r.split(" | ")[1] for r in rows] == [f"`{r.variant}`" for r in ablation.TABLES["table3"]]
    assert "| 1/1 |" in rows[0] and "| 1/1 |" in rows[1]
    assert all("not yet run" in r for r in rows[2:])
    metrics = json.loads((out / "base" / "seed0" / "eval" / "metrics.json").read_text())
    cell = f"{metrics['mean']['t_mean']:.2f} | {metrics['mean']['t_median']:.2f}"
    assert cell in rows[0]
    assert summary["tables"]["table3"]["base"]["simulated"]["mean"]["t_mean"]["values"] == [metrics["mean"]["t_mean"]]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["runs"]["+ga"]["0"] == json.loads((out / "+ga/seed0/eval/metrics.json").read_text())["mean"]
    assert set(json.loads((out / "timings.json").read_text())) == {"base/seed0", "+ga/seed0"}
    assert f"`python -m examples.hypliloc.studies.ablation --tables table3 --seeds 1 --epochs 1 --out {out} --data {data}`" in table
    assert not (out / "outlier.md").exists()  # the full model did not run
    assert not (out / "table4.md").exists() and set(on_disk["tables"]) == {"table3", "table4", "table5"}
    assert on_disk["tables"]["table5"]["3d"]["simulated"]["mean"]["t_mean"]["values"] == [
        on_disk["runs"]["+ga"]["0"]["t_mean"]]  # Table 5's 3D row is the +ga run

    # a second call trains nothing
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/seed0/train/last.pt")}
    capsys.readouterr()
    ablation.run_study(out, data, **kw)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert "(2 done, 0 to do)" in capsys.readouterr().err

    # Table 5's "3D" row is the +ga network: reported from the same run, not retrained
    ablation.run_study(out, data, **{**kw, "tables": ["table5"], "variants": ["3d"]})
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    row_3d = next(line for line in (out / "table5.md").read_text().splitlines() if line.startswith("| 3D | "))
    assert "| 1/1 |" in row_3d and "(run of `+ga`)" in row_3d

    # another configuration over the finished runs is refused, naming the field
    with pytest.raises(ValueError, match="epochs"):
        ablation.run_study(out, data, **{**kw, "epochs": 2})
    # so is a changed model preset (config.json names only the preset): model.json records the whole ModelConfig
    record = out / "base" / "seed0" / "model.json"
    assert json.loads(record.read_text())["graph_attention_3d"] is False
    record.write_text(json.dumps({**json.loads(record.read_text()), "fusion_layout": "other"}))
    with pytest.raises(ValueError, match="fusion_layout"):
        ablation.run_study(out, data, **kw)


def test_partial_run_resumes(ablation, tmp_path):
    """An interrupted training (last.pt short of its epochs, nothing evaluated) continues where it stopped."""
    from hypliloc.prepare import prepare_data
    from hypliloc.train import train

    out, data = tmp_path / "abl", tmp_path / "sim"
    from hypliloc.sim.simulator import simulate

    simulate(data, config=SimConfig.tiny(), workers=1, progress=False)
    import dataclasses

    cfg = dataclasses.replace(ablation.variant_config("base", 0, 2), **FAST)
    cache = prepare_data("sim", str(data), cfg, cache=str(data / "hypliloc_cache"), progress=False)
    directory = ablation.run_dir(out, "base", 0)
    train(cfg, cache, directory / "train", progress=False, stop_after=1)
    first = (directory / "train" / "log.jsonl").read_text().splitlines()
    assert len(first) == 1 and ablation.run_state(directory, cfg) == "partial"

    ablation.run_study(out, data, tables=["table3"], variants=["base"], seeds=1, epochs=2,
                       sim_config=SimConfig.tiny(), overrides=FAST, workers=1)
    log = (directory / "train" / "log.jsonl").read_text().splitlines()
    assert len(log) == 2 and log[0] == first[0]  # epoch 1 kept, epoch 2 added
    assert json.loads((directory / "eval" / "metrics.json").read_text())["epoch"] in (1, 2)
    assert json.loads((out / "timings.json").read_text())["base/seed0"]["epochs_trained"] == 1


def test_base_model_overrides(ablation):
    """--model changes the network under every row: rows keep their own overrides, equal networks share a run,
    and the command written into the tables reproduces the overrides."""
    from hypliloc.config import parse_key_values

    no_ga = {"graph_attention_3d": False}
    assert ablation.canonical_variant("+ga") == "+ga"
    assert ablation.canonical_variant("+ga", no_ga) == "base"  # without GA the two rows are one network
    cfg = ablation.variant_config("+metric", 0, 2, model={"sa_radii": (8.0, 16.0)})
    assert cfg.model_overrides["sa_radii"] == (8.0, 16.0)
    assert ablation.variant_config("base", 0, 2, model={"graph_attention_3d": True}).model_overrides[
        "graph_attention_3d"] is False  # the row's own override wins
    for bad, match in (({"modalities": ("3d",)}, "modalities"), ({"sa_radi": (1.0, 2.0)}, "sa_radi"),
                       ({"attention_style": "nonsense"}, "attention_style")):
        with pytest.raises(ValueError, match=match):
            ablation.check_base_model(bad)

    model = {"sa_radii": (8.0, 16.0), "attention_style": "transformer"}
    command = ablation.study_command("table3", 3, 8, Path("runs/x"), Path("data/sim"), model=model)
    import shlex

    words = shlex.split(command)
    given = words[words.index("--model") + 1:]
    assert parse_key_values(given, "--model") == model
    text = ablation.table_markdown("table3", {}, [0], command, model)
    assert "Base model: the tiny preset with" in text and "sa_radii" in text
    assert "Base model" not in ablation.table_markdown("table3", {}, [0], "CMD")


def test_the_study_pins_what_its_committed_tables_were_trained_with(ablation):
    """The tiny presets changed after the tables were run; each run of the study still gets the old settings."""
    config = ablation.variant_config("+metric", 0, 8)
    assert (config.amp, config.batch_size, config.processes, config.threads, config.num_workers) == (
        "none", 16, 1, 1, 1)
    assert config.sq_init == 0.0
    assert config.preprocess == {"projection": "sph", "rotation_frame": "world"}  # full FPS, no pool
    assert config.model_overrides["sa_neighbours"] == (16, 16)
    assert config.model_overrides["sampling"] == "fps"


# ---------------------------------------------------------------------------------------------------------------
# records (--record), the docs tables (--docs) and the check that ties the docs to the records

import re  # noqa: E402
import shutil  # noqa: E402

RECORD_FILES = {"metrics.json", "run.json", "epochs.csv", "config.toml", "timing.json"}
BLOCKS = ("table3", "table4", "table5", "outlier")


@pytest.fixture(scope="module")
def recorded(ablation, tmp_path_factory):
    """A 1-epoch study of two Table 3 rows, one seed, with its records, laid out as in a clone: ``runs/abl``,
    ``data/sim``, ``docs/runs/ablation`` under ``root`` (the records' paths are relative to it). Read only."""
    root = tmp_path_factory.mktemp("clone")
    out, data, record = root / "runs" / "abl", root / "data" / "sim", root / "docs" / "runs" / "ablation"
    kw = dict(tables=["table3"], variants=["base", "+ga"], seeds=1, epochs=1, sim_config=SimConfig.tiny(),
              overrides=FAST, workers=1, root=root)
    summary = ablation.run_study(out, data, record=record, **kw)
    return {"root": root, "out": out, "data": data, "record": record, "kw": kw, "summary": summary}


def _no_training(ablation, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a run was trained")

    monkeypatch.setattr(ablation, "train_and_evaluate", refuse)


def _rows(text: str) -> dict[str, list[str]]:
    """The body rows of the markdown tables in ``text`` by their first cell."""
    rows = {}
    for line in text.splitlines():
        if line.startswith("| ") and not set(line) <= set("|-: "):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            rows.setdefault(cells[0], cells)
    return rows


def _cells_of(metrics: dict) -> list[str]:
    return [f"{metrics['mean'][s]:.2f}" for s in ("t_mean", "t_median", "r_mean", "r_median")]


def test_records_are_written_and_a_rerun_on_an_empty_out_trains_nothing(ablation, recorded, tmp_path, monkeypatch,
                                                                        capsys):
    record, root = recorded["record"], recorded["root"]
    assert sorted(p.relative_to(record).as_posix() for p in record.glob("*/*")) == ["+ga/seed0", "base/seed0"]
    for run in ("base", "+ga"):
        directory = record / run / "seed0"
        assert {p.name for p in directory.iterdir()} == RECORD_FILES  # never a checkpoint
        for path in directory.iterdir():  # relative paths only
            text = path.read_text()
            assert str(root) not in text and not re.findall(r"(?<![\w.])/(?:work|tmp|root|home)/\S*", text), path
        metrics = json.loads((directory / "metrics.json").read_text())
        assert metrics["checkpoint"] == f"runs/abl/{run}/seed0/train/best.pt"
        assert metrics["mean"] == json.loads((recorded["out"] / run / "seed0/eval/metrics.json").read_text())["mean"]
        assert json.loads((directory / "timing.json").read_text())["epochs_trained"] == 1
    assert not list(record.rglob(".*"))  # no staging directory left
    table = (recorded["out"] / "table3.md").read_text()  # from the records
    rows = _rows(table)
    assert rows["base model"][3:7] == _cells_of(json.loads((record / "base/seed0/metrics.json").read_text()))
    assert rows["+ spherical-projection backbone"][3:] == ["not recorded"] * 4 + ["0/1", "not recorded"]
    assert ("`python -m examples.hypliloc.studies.ablation --tables table3 --seeds 1 --epochs 1 --record docs/runs/ablation "
            "--data data/sim`") in table
    assert recorded["summary"]["source"] == {"records": "docs/runs/ablation"}

    # another machine: the same records, an empty --out and no city; nothing is trained, nothing simulated
    _no_training(ablation, monkeypatch)
    fresh = tmp_path / "runs" / "abl"
    capsys.readouterr()
    summary = ablation.run_study(fresh, tmp_path / "no-city", record=record, **recorded["kw"])
    assert "(2 done, 0 to do; 2 recorded, 0 to record" in capsys.readouterr().err
    assert not (tmp_path / "no-city").exists() and not list(fresh.glob("*/seed0"))
    assert _rows((fresh / "table3.md").read_text()) == rows
    assert summary["runs"] == recorded["summary"]["runs"]
    assert set(summary["timings"]) == {"base/seed0", "+ga/seed0"}
    # Table 5's 3D row is the +ga run's record
    ablation.run_study(fresh, tmp_path / "no-city", record=record, **{**recorded["kw"], "tables": ["table5"],
                                                                       "variants": ["3d"]})
    assert _rows((fresh / "table5.md").read_text())["3D"][3:7] == rows["+ global graph attention"][3:7]


def test_finished_runs_of_out_are_recorded_without_training(ablation, recorded, tmp_path, monkeypatch):
    out = tmp_path / "abl"
    shutil.copytree(recorded["out"], out)
    _no_training(ablation, monkeypatch)
    record = tmp_path / "records"
    ablation.run_study(out, recorded["data"], record=record, **recorded["kw"])
    for run in ("base", "+ga"):
        assert {p.name for p in (record / run / "seed0").iterdir()} == RECORD_FILES
        assert (json.loads((record / run / "seed0/metrics.json").read_text())["mean"]
                == json.loads((recorded["record"] / run / "seed0/metrics.json").read_text())["mean"])


def test_a_record_of_another_configuration_is_refused_naming_the_field(ablation, recorded, tmp_path, monkeypatch):
    _no_training(ablation, monkeypatch)
    record = tmp_path / "records"
    shutil.copytree(recorded["record"], record)
    kw = {**recorded["kw"], "record": record}
    empty = tmp_path / "empty-out"
    with pytest.raises(ValueError,
                       match=r"record of another configuration \(run.json configs.train fields \['epochs'\]"):
        ablation.run_study(empty, recorded["data"], **{**kw, "epochs": 2})

    run_json = record / "base" / "seed0" / "run.json"
    saved = run_json.read_text()
    run = json.loads(saved)
    run["configs"]["model"]["fusion_layout"] = "other"
    run_json.write_text(json.dumps(run))
    with pytest.raises(ValueError, match="configs.model fields \\['fusion_layout'\\]"):
        ablation.run_study(empty, recorded["data"], **kw)
    run_json.write_text(saved)

    toml = record / "+ga" / "seed0" / "config.toml"
    toml.write_text(toml.read_text().replace("lr = 0.001\n", "lr = 0.002\n"))
    with pytest.raises(ValueError, match=r"config.toml \[train\] fields \['lr'\]"):
        ablation.run_study(empty, recorded["data"], **kw)
    # also when only the tables read it (a run not selected this time)
    with pytest.raises(ValueError, match="lr"):
        ablation.run_study(empty, recorded["data"], **{**kw, "variants": ["base"]})
    shutil.rmtree(record / "+ga")

    (record / "base" / "seed0" / "epochs.csv").unlink()
    with pytest.raises(ValueError, match="incomplete record.*epochs.csv"):
        ablation.run_study(empty, recorded["data"], **kw)


def _doc(tmp_path: Path, blocks=BLOCKS) -> Path:
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nintro\n\n" + "".join(
        f"## {b}\n\n<!-- ablation-{b}:begin -->\nold {b}\n<!-- ablation-{b}:end -->\n\nprose after {b}\n\n"
        for b in blocks))
    return doc


def _block(text: str, name: str) -> str:
    return text.split(f"<!-- ablation-{name}:begin -->\n", 1)[1].split(f"<!-- ablation-{name}:end -->", 1)[0]


def test_docs_tables_are_the_records_numbers_and_not_recorded_for_the_rest(ablation, recorded, tmp_path,
                                                                           monkeypatch):
    _no_training(ablation, monkeypatch)
    doc = _doc(tmp_path)
    ablation.run_study(tmp_path / "out", recorded["data"], record=recorded["record"], docs=doc, report_only=True,
                       **{**recorded["kw"], "tables": ["table3", "table4", "table5"]})
    text = doc.read_text()
    assert not any(f"old {b}" in text for b in BLOCKS)
    assert text.startswith("# Results\n\nintro\n\n## table3\n\n<!-- ablation-table3:begin")
    assert all(f"prose after {b}" in text for b in BLOCKS)
    base = json.loads((recorded["record"] / "base/seed0/metrics.json").read_text())
    ga = json.loads((recorded["record"] / "+ga/seed0/metrics.json").read_text())
    baseline = f"{base['baseline']['t_mean']:.2f} / {base['baseline']['r_mean']:.2f}"

    t3 = _block(text, "table3")
    assert t3.startswith("Command: `python -m examples.hypliloc.studies.ablation --tables table3 --seeds 1 --epochs 1 --record "
                         "docs/runs/ablation --data data/sim` (every number below from the records under "
                         "`docs/runs/ablation/`).\n\n| row | variant | paper Full-8 (m / deg) |")
    rows = _rows(t3)
    assert rows["base model"] == ["base model", "`base`", "9.78 / 1.99", *_cells_of(base), "1/1", baseline]
    assert rows["+ global graph attention"][3:7] == _cells_of(ga)
    for label in ("+ spherical-projection backbone", "+ learnable metric (full model)",
                  "full model w/o Euclidean branch"):
        assert rows[label][2:] == [rows[label][2]] + ["not recorded"] * 4 + ["0/1", "not recorded"]
    assert rows["+ learnable metric (full model)"][2] == "5.82 / 0.97"  # the paper's Full-8 column stays
    assert all(cells[3:7] == ["not recorded"] * 4 for cells in _rows(_block(text, "table4")).values()
               if cells[0] != "row")
    t5 = _rows(_block(text, "table5"))
    assert t5["3D"][1:] == ["`3d` (run of `+ga`)", "8.91 / 1.74", *_cells_of(ga), "1/1", baseline]
    assert t5["Sph."][3:] == ["not recorded"] * 4 + ["0/1", "not recorded"]
    outlier = _rows(_block(text, "outlier"))
    assert outlier["none"] == ["none", "5.82 / 0.97", "100.0"] + ["not recorded"] * 3
    assert len(outlier) == 1 + 7 and not re.search(r"\d+\.\d+ ±", _block(text, "outlier"))


def test_docs_need_records_and_their_markers_before_anything_trains(ablation, recorded, tmp_path, monkeypatch):
    _no_training(ablation, monkeypatch)
    with pytest.raises(ValueError, match="--record"):
        ablation.run_study(tmp_path / "out", recorded["data"], docs=_doc(tmp_path), **recorded["kw"])
    with pytest.raises(SystemExit):
        ablation.main(["--docs", str(_doc(tmp_path)), "--dry-run"])
    doc = _doc(tmp_path, blocks=("table3", "table4", "table5"))  # no outlier markers
    with pytest.raises(ValueError, match="ablation-outlier"):  # before +sph would train
        ablation.run_study(tmp_path / "out", recorded["data"], record=recorded["record"], docs=doc,
                           **{**recorded["kw"], "variants": ["+sph"]})


def test_the_docs_tie_check_fails_on_a_number_the_records_do_not_give(ablation, recorded, tmp_path, monkeypatch):
    _no_training(ablation, monkeypatch)
    doc = _doc(tmp_path)
    study = dict(seeds=1, epochs=1, data=recorded["data"], overrides=FAST, root=recorded["root"])
    ablation.run_study(tmp_path / "out", recorded["data"], record=recorded["record"], docs=doc, report_only=True,
                       **{**recorded["kw"], "tables": None, "variants": None})  # every table, nothing trained
    assert ablation.docs_mismatches(doc, recorded["record"], **study) == []
    good = doc.read_text()
    base = json.loads((recorded["record"] / "base/seed0/metrics.json").read_text())
    t_mean = f"{base['mean']['t_mean']:.2f}"

    def changed(old: str, new: str, block: str = "table3") -> list[str]:
        inner = _block(good, block)
        assert old in inner
        doc.write_text(good.replace(inner, inner.replace(old, new, 1)))
        return ablation.docs_mismatches(doc, recorded["record"], **study)

    wrong = f"{float(t_mean) + 0.01:.2f}"
    problems = changed(f"| {t_mean} |", f"| {wrong} |")
    assert len(problems) == 1 and "row 'base model', column 't mean (m)'" in problems[0]
    assert f"the doc has '{wrong}', the records give '{t_mean}'" in problems[0]
    assert changed("| 9.78 / 1.99 |", "| 9.70 / 1.99 |")  # the paper's column is checked too
    problems = changed("not recorded", "12.34", "table4")  # a number where no record is
    assert len(problems) == 1 and "'12.34'" in problems[0] and "'not recorded'" in problems[0]
    assert changed("--epochs 1", "--epochs 8")  # the command line too
    doc.write_text(good.replace("<!-- ablation-outlier:end -->", ""))
    assert any("ablation-outlier" in p for p in ablation.docs_mismatches(doc, recorded["record"], **study))
    doc.write_text(good)
    assert ablation.docs_mismatches(doc, recorded["record"], **{**study, "seeds": 2})  # 1/1 against 1/2
    with pytest.raises(ValueError, match="epochs"):  # records of another study are refused, not compared
        ablation.docs_mismatches(doc, recorded["record"], **{**study, "epochs": 2})
