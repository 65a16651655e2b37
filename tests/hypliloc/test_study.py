"""hypliloc.study: run states and their refusals, the shared runs of equal networks, the time estimate, mean +- std.

The end-to-end paths (train, resume, evaluate a run) run in tests/hypliloc/studies/test_ablation.py and
tests/hypliloc/test_demo.py; here each rule is checked on directories written by hand."""

from __future__ import annotations

import json
import math
import statistics

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hypliloc import study
from hypliloc.checkpoint import FORMAT, atomic_save
from hypliloc.config import get_preset


def _last_pt(train_dir, config, epoch):
    atomic_save({"format": FORMAT, "epoch": epoch, "config": config.to_dict()}, train_dir / "last.pt")


def test_training_progress_follows_last_pt(tmp_path):
    config = get_preset("tiny", epochs=3)
    assert study.training_progress(tmp_path, config) == "fresh"
    for epoch, state in ((1, "partial"), (2, "partial"), (3, "done"), (4, "done")):
        _last_pt(tmp_path, config, epoch)
        assert study.training_progress(tmp_path, config) == state
    with pytest.raises(ValueError, match="another configuration"):
        study.training_progress(tmp_path, get_preset("tiny", epochs=3, lr=0.5))


def test_run_state_and_its_refusals(tmp_path):
    config = get_preset("tiny", epochs=2)
    run = tmp_path / "run"
    assert study.run_state(run, config) == "fresh"
    (run / "train").mkdir(parents=True)
    (run / "train" / "config.json").write_text(json.dumps(config.to_dict()))
    (run / "model.json").write_text(json.dumps(study.resolved_model(config)))
    _last_pt(run / "train", config, 1)
    assert study.run_state(run, config) == "partial"
    (run / "eval").mkdir()
    (run / "eval" / "metrics.json").write_text("{}")
    assert study.run_state(run, config) == "done"
    # the device may change between a run and its continuation; nothing else may
    assert study.run_state(run, get_preset("tiny", epochs=2, device="cpu")) == "done"
    with pytest.raises(ValueError, match=r"train/config.json fields \['lr'\]"):
        study.run_state(run, get_preset("tiny", epochs=2, lr=0.5))
    (run / "model.json").write_text(json.dumps({**study.resolved_model(config), "heads": 99}))
    with pytest.raises(ValueError, match=r"model.json fields \['heads'\]"):
        study.run_state(run, config)
    with pytest.raises(ValueError, match="already evaluated"):
        (run / "model.json").write_text(json.dumps(study.resolved_model(config)))
        study.train_and_evaluate(config, tmp_path / "no-cache", run)


def test_a_record_with_a_none_model_override_is_its_configuration(tmp_path):
    """A run whose model override is None (the ablation's "w/o M": ``metric=None``) has it as ``{ none = true }``
    in its config.toml (TOML has no null); its record is the record of its configuration, a record of the run with
    the metric is refused, and so is a config.toml that lost the None (a comment in its place)."""
    from hypliloc.record import RUN_FILES
    from hypliloc.rundir import write_resolved_config

    config = get_preset("tiny", epochs=2, model_overrides={"metric": None, "sa_neighbours": (16, 16)})
    record = tmp_path / "record"
    record.mkdir()
    for name in RUN_FILES:
        (record / name).write_text("{}")
    (record / "run.json").write_text(json.dumps({"configs": {"train": study._jsonable(config.to_dict()),
                                                              "model": study.resolved_model(config)}}))
    write_resolved_config(record, config, "data/sim/cache")
    text = (record / "config.toml").read_text()
    assert "metric = { none = true }" in text
    assert study.record_state(record, config) == "done"
    with pytest.raises(ValueError, match="another configuration"):
        study.record_state(record, get_preset("tiny", epochs=2, model_overrides={"sa_neighbours": (16, 16)}))
    (record / "config.toml").write_text(text.replace("metric = { none = true }", "# metric: None"))
    with pytest.raises(ValueError, match="another configuration.*config.toml"):
        study.record_state(record, config)


@given(st.lists(st.integers(0, 5), min_size=1, max_size=8), st.integers(0, 7))
def test_shared_name_is_the_first_equal_network(networks, pick):
    names = [f"v{i}" for i in range(len(networks))]
    network = dict(zip(names, networks)).__getitem__
    name = names[pick % len(names)]
    shared = study.shared_name(name, names, network)
    assert network(shared) == network(name)
    assert names.index(shared) == min(i for i, n in enumerate(names) if network(n) == network(name))
    assert study.shared_name("elsewhere", names, lambda n: n) == "elsewhere"


@given(st.lists(st.tuples(st.sampled_from("ab"), st.floats(1, 1e4), st.integers(1, 20)), min_size=1, max_size=6),
       st.lists(st.tuples(st.sampled_from("abc"), st.integers(1, 30)), min_size=1, max_size=6))
def test_estimate_is_the_class_rate_times_the_epochs(finished, todo):
    timings = {f"{cls}{i}/seed0": {"train_s": sec, "eval_s": 0.0, "epochs_trained": ep}
               for i, (cls, sec, ep) in enumerate(finished)}
    keys = [(f"{cls}{i}", 0) for i, (cls, _) in enumerate(todo)]
    epochs = {key: ep for key, (_, ep) in zip(keys, todo)}
    rates: dict[str, list[float]] = {}
    for cls, sec, ep in finished:
        rates.setdefault(cls, []).append(sec / ep)
    every = [r for v in rates.values() for r in v]
    want = sum(statistics.fmean(rates.get(k[0][0]) or every) * epochs[k] for k in keys)
    text = study.estimate_remaining(keys, epochs, timings, cost_class=lambda name: name[0])
    assert text == (f"about {want / 60:.0f} min" if want >= 60 else "under a minute")


def test_estimate_without_measurements():
    key = ("x", 0)
    assert study.estimate_remaining([], {}, {}, str) == "nothing to do"
    assert study.estimate_remaining([key], {key: 3}, {}, str) == "unknown until a run has finished"
    timings = {"a/seed0": {"train_s": 120.0, "eval_s": 0.0, "epochs_trained": 0}}  # a resumed run: no rate
    assert study.estimate_remaining([key], {key: 3}, timings, str) == "unknown until a run has finished"


def test_mean_std_formatting():
    assert study.format_mean_std([1.0, 2.0, 3.0]) == "2.00 ± 1.00"
    assert study.format_mean_std([5.0, 7.0], digits=1) == "6.0 ± 1.4"  # sample std: sqrt(2)
    assert study.format_mean_std([4.25]) == "4.25"  # one seed: no spread to report
    assert study.format_mean_std([]) == "not yet run"
    m, s = study.mean_std([10.0, 12.0, 17.0])
    assert m == pytest.approx(13.0) and s == pytest.approx(((9 + 1 + 16) / 2) ** 0.5)
    with pytest.raises(ValueError, match="no values"):
        study.mean_std([])
    with pytest.raises(ValueError, match="non-finite"):
        study.mean_std([1.0, float("nan")])
    with pytest.raises(ValueError, match="non-finite"):
        study.mean_std([1.0, math.inf])
