"""TrainConfig presets, validation, the CLI flags generated from its fields, and the one default preset of every
command."""

from __future__ import annotations

import argparse

import pytest

from hypliloc.config import (DEFAULT_PRESET, PRESETS, TrainConfig, add_config_arguments, config_from_args,
                             get_preset)
from hypliloc.train import add_arguments


def parse(argv):
    p = argparse.ArgumentParser()
    add_config_arguments(p)
    return config_from_args(p.parse_args(argv))


def test_presets():
    paper = PRESETS["paper"]
    assert (paper.epochs, paper.batch_size, paper.lr, paper.weight_decay) == (150, 32, 1e-4, 5e-4)
    assert (paper.schedule, paper.step_size, paper.gamma, paper.model) == ("step", 20, 0.5, "paper")
    assert (paper.sx_init, paper.sq_init, paper.preprocess) == (0.0, 2.0, {})
    assert (paper.threads, paper.processes, paper.num_workers, paper.eval_every) == (0, 1, 2, 1)
    assert PRESETS["tiny"].model == "tiny"
    assert TrainConfig.from_dict(paper.to_dict()) == paper


def test_the_field_defaults_are_the_tiny_preset():
    assert DEFAULT_PRESET == "tiny"
    assert TrainConfig() == PRESETS["tiny"] == PRESETS[DEFAULT_PRESET]
    tiny = TrainConfig()
    assert (tiny.model, tiny.preprocess, tiny.epochs, tiny.batch_size, tiny.lr, tiny.weight_decay) == (
        "tiny", {"sampling": "random"}, 10, 32, 1e-3, 0.0)
    assert (tiny.schedule, tiny.sq_init, tiny.threads, tiny.processes, tiny.num_workers, tiny.eval_every) == (
        "cosine", 2.0, 1, 2, 0, 2)
    # the paper preset is written out: every field it does not name is the tiny recipe's, equal in both
    differ = {k for k, v in PRESETS["paper"].to_dict().items() if tiny.to_dict()[k] != v}
    assert differ == {"model", "preprocess", "epochs", "lr", "weight_decay", "schedule", "threads", "processes",
                      "num_workers", "eval_every"}
    assert TrainConfig().preprocess is not TrainConfig().preprocess  # a fresh dict each time


def _default_preset(command, argv):
    from hypliloc.cli import build_parser

    parser = build_parser(only=command)
    return getattr(parser.subcommands[command].parse_args(argv), "preset", None)


def test_every_command_defaults_to_the_same_preset(tmp_path, monkeypatch):
    from hypliloc import demo
    from hypliloc.data import preprocess as pp
    from hypliloc.prepare import prepare_data

    root = str(tmp_path)
    assert _default_preset("preprocess", ["--dataset", "sim", "--root", root]) == DEFAULT_PRESET
    assert _default_preset("train", ["--data", root, "--out", root]) == DEFAULT_PRESET
    assert _default_preset("bench", []) == DEFAULT_PRESET  # a model preset: the tiny training preset's model
    assert PRESETS[DEFAULT_PRESET].model == DEFAULT_PRESET
    # evaluate takes no preset: the network is the checkpoint's
    assert _default_preset("evaluate", ["--checkpoint", root, "--data", root, "--out", root]) is None
    # the demo trains the same preset (stopped as soon as it asks for it)
    asked = []

    def stop(name, **overrides):
        asked.append(name)
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "get_preset", stop)
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(str(tmp_path / "out"), str(tmp_path / "data"))
    assert asked == [DEFAULT_PRESET]
    # the cache `hypliloc preprocess` makes without a preset is the one `hypliloc train --dataset` makes for the
    # default training preset: one key, so either command finds the other's cache
    made = []
    monkeypatch.setattr(pp, "preprocess", lambda dataset, root, cache_dir=None, config=None, **kw: made.append(config))
    prepare_data("sim", root, TrainConfig(), progress=False)
    assert made == [pp.PRESETS[DEFAULT_PRESET]] and made[0].key() == pp.PRESETS[DEFAULT_PRESET].key()


def test_flags_override_the_preset():
    cfg = parse(["--preset", "paper", "--batch-size", "8", "--lr", "3e-4", "--amp", "bf16", "--augment", "false",
                 "--model-overrides", "sampling='prefix'", "--model-overrides", "modalities=('3d',)"])
    assert cfg.batch_size == 8 and cfg.lr == 3e-4 and cfg.amp == "bf16" and cfg.augment is False
    assert cfg.model_overrides == {"sampling": "prefix", "modalities": ("3d",)}
    assert cfg.epochs == 150  # untouched fields keep the preset's values
    assert parse([]) == PRESETS["tiny"]


def test_every_field_is_a_flag():
    p = argparse.ArgumentParser()
    add_arguments(p)
    flags = {a.dest for a in p._actions}
    assert {f for f in TrainConfig.__dataclass_fields__} <= flags
    assert {"data", "dataset", "root", "out", "resume", "preset"} <= flags


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"schedule": "linear"}, "schedule='linear'"),
        ({"amp": "fp16"}, "amp='fp16'"),
        ({"epochs": 0}, "epochs must be >= 1"),
        ({"lr": 0.0}, "lr must be > 0"),
        ({"gamma": 1.5}, "gamma"),
        ({"nonfinite": "ignore"}, "nonfinite"),
        ({"num_workers": -1}, "num_workers"),
        ({"threads": -2}, "threads"),
    ],
)
def test_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        get_preset("tiny", **bad)


def test_bad_names():
    with pytest.raises(ValueError, match="unknown training preset 'huge'"):
        get_preset("huge")
    with pytest.raises(ValueError, match="bad override"):
        get_preset("tiny", nope=1)
    with pytest.raises(ValueError, match=r"unknown TrainConfig fields: \['nope'\]"):
        TrainConfig.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse(["--preprocess", "novalue"])


def test_check_fields_names_the_nearest_field_and_the_type():
    import dataclasses
    import json

    from hypliloc.config import check_fields
    from hypliloc.data.preprocess import PRESETS as PP_PRESETS, PreprocessConfig
    from hypliloc.model.config import MODEL_PRESETS, ModelConfig

    for cls, presets in ((ModelConfig, MODEL_PRESETS), (PreprocessConfig, PP_PRESETS)):
        for preset in presets.values():  # every preset's own values pass, as they are and read back from JSON
            check_fields(cls, dataclasses.asdict(preset), "x")
            check_fields(cls, json.loads(json.dumps(dataclasses.asdict(preset))), "x")
    check_fields(ModelConfig, {"curvature": 1, "sa_radii": [4, 8.5], "metric": None}, "x")  # ints are numbers
    with pytest.raises(ValueError, match="^--m: unknown ModelConfig field 'hedas'; did you mean heads\\?$"):
        check_fields(ModelConfig, {"hedas": 4}, "--m")
    with pytest.raises(ValueError, match="unknown ModelConfig field 'zzz'; known: \\["):
        check_fields(ModelConfig, {"zzz": 4}, "--m")
    for bad, wanted in [({"heads": True}, "an int"), ({"heads": "4"}, "an int"), ({"curvature": "0.1"}, "a number"),
                        ({"learnable_curvature": 1}, "True or False"), ({"image_shape": (1, 32)}, "a tuple of 3 ints"),
                        ({"sa_mlps": ((64, 64.5),)}, "a tuple of tuples of ints"),
                        ({"bev_shape": 3}, "a tuple of 3 ints or None")]:
        with pytest.raises(ValueError, match=f"^--m: {next(iter(bad))} = .*: expected {wanted}$"):
            check_fields(ModelConfig, bad, "--m")
    with pytest.raises(ValueError, match="fps_pool = 2.5: expected an int or None"):
        check_fields(PreprocessConfig, {"fps_pool": 2.5}, "--preprocess")


def test_key_value_flags_are_checked_where_applied():
    with pytest.raises(ValueError, match="--model-overrides .*unknown ModelConfig field 'sampilng'; did you mean "
                                         "sampling\\?"):
        parse(["--model-overrides", "sampilng='prefix'"])
    with pytest.raises(ValueError, match="--preprocess .*width = 1.5: expected an int"):
        parse(["--preprocess", "width=1.5"])
    assert parse(["--preprocess", "max_range=100"]).preprocess["max_range"] == 100  # an int is a number
