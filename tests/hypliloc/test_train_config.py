"""TrainConfig presets, validation and the CLI flags generated from its fields."""

from __future__ import annotations

import argparse

import pytest

from hypliloc.config import PRESETS, TrainConfig, add_config_arguments, config_from_args, get_preset
from hypliloc.train import add_arguments


def parse(argv):
    p = argparse.ArgumentParser()
    add_config_arguments(p)
    return config_from_args(p.parse_args(argv))


def test_presets():
    paper = PRESETS["paper"]
    assert (paper.epochs, paper.batch_size, paper.lr, paper.weight_decay) == (150, 32, 1e-3, 5e-4)
    assert (paper.schedule, paper.step_size, paper.gamma, paper.model) == ("step", 20, 0.5, "paper")
    assert PRESETS["tiny"].model == "tiny"
    assert TrainConfig.from_dict(paper.to_dict()) == paper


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
