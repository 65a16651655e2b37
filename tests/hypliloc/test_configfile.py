"""--config FILE (TOML): file values become flag defaults, flags override them, the resolved file feeds back."""

from __future__ import annotations

import argparse
import json

import pytest

from hypliloc import configfile, tomlwriter
from hypliloc.cli import main
from hypliloc.config import config_from_args, get_preset
from hypliloc.train import add_arguments


def test_dumps_reads_back():
    cfg = get_preset("tiny", model_overrides={"sa_radii": (0.2, 0.4), "hyperbolic": False}, lr=3e-4,
                     preprocess={"fov_deg": None, "crop_bottom_half": True})
    text = tomlwriter.dumps({"train": {"data": 'a "quoted" path', **cfg.to_dict()}})
    back = configfile.tomllib.loads(text)["train"]
    assert back["data"] == 'a "quoted" path' and back["lr"] == 3e-4 and back["augment"] is True
    assert back["model_overrides"] == {"sa_radii": [0.2, 0.4], "hyperbolic": False}
    assert back["preprocess"] == {"fov_deg": {"none": True}, "crop_bottom_half": True}  # TOML has no null
    assert tomlwriter.decode_none(back["preprocess"]) == {"fov_deg": None, "crop_bottom_half": True}


@pytest.mark.parametrize("overrides", [{"metric": None}, {"metric": None, "metric_init": None, "heads": 2},
                                       {"metric": "free"}, {}])
def test_a_config_toml_gives_back_its_none_overrides(tmp_path, overrides):
    """config.toml gives the run again when an override is None: the tiny model's metric is "free", so a run with
    ``metric=None`` (the ablation's "w/o M") read back with the None lost would train with the metric."""
    from hypliloc.rundir import write_resolved_config

    config = get_preset("tiny", epochs=2, model_overrides=overrides)
    write_resolved_config(tmp_path, config, "data/sim/cache")
    p = _parser()
    configfile.apply_defaults(p, configfile.load(tmp_path / "config.toml")["train"], tmp_path / "config.toml",
                              "train")
    back = config_from_args(p.parse_args(["--out", str(tmp_path / "o")]))
    assert back == config
    assert back.model_overrides == overrides


def test_none_in_a_file(tmp_path, capsys):
    """``{ none = true }`` is None: an override's None; a flag's default (the preset's value); refused for a flag
    that must have a value, and a None inside an array has no TOML form at all."""
    f = tmp_path / "n.toml"
    f.write_text('[train]\nlr = { none = true }\n[train.model_overrides]\nmetric = { none = true }\n')
    p = _parser()
    configfile.apply_defaults(p, configfile.load(f)["train"], f, "train")
    cfg = config_from_args(p.parse_args(["--data", "d", "--out", "o"]))
    assert cfg.model_overrides == {"metric": None} and cfg.lr == get_preset("tiny").lr
    line = _file_error(tmp_path, capsys, "[train]\nout = { none = true }\n")
    assert "out = { none = true }: --out needs a value" in line
    with pytest.raises(ValueError, match="cannot hold None inside an array"):
        tomlwriter.dumps({"train": {"sa_radii": [1.0, None]}})


def _parser():
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p


def test_file_values_are_defaults_and_flags_override(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('[train]\npreset = "tiny"\nlr = 0.002\nepochs = 7\nout = "from-file"\n'
                 '[train.model_overrides]\nsa_radii = [0.3, 0.6]\n')
    p = _parser()
    configfile.apply_defaults(p, configfile.load(f)["train"], f, "train")
    args = p.parse_args(["--epochs", "3", "--model-overrides", "heads=4"])  # --out comes from the file
    cfg = config_from_args(args)
    assert (cfg.lr, cfg.epochs, args.out) == (0.002, 3, "from-file")
    assert cfg.model_overrides == {"sa_radii": (0.3, 0.6), "heads": 4}


def test_config_file_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nlearning_rate = 1\n")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "unknown keys ['learning_rate']" in capsys.readouterr().err
    bad.write_text("[train\n")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.toml: not a valid TOML file" in capsys.readouterr().err
    bad.write_text('[train]\nschedule = "linear"\n')
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "schedule = 'linear' is not one of" in capsys.readouterr().err
    assert main(["evaluate", "--config", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: no such config file" in capsys.readouterr().err


def test_train_writes_a_config_that_gives_the_run_again(tmp_path, tiny_cache):
    f = tmp_path / "run.toml"
    f.write_text(f'[train]\ndata = "{tiny_cache}"\nepochs = 1\nbatch_size = 4\nnum_workers = 0\n'
                 'eval_batch_size = 4\nlr = 0.0005\n')
    assert main(["train", "--config", str(f), "--out", str(tmp_path / "a"), "--no-progress", "--seed", "5"]) == 0
    written = tmp_path / "a" / "config.toml"
    assert main(["train", "--config", str(written), "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    a, b = (json.loads((tmp_path / d / "config.json").read_text()) for d in "ab")
    assert a == b and a["lr"] == 0.0005 and a["seed"] == 5 and a["epochs"] == 1


def test_bench_and_evaluate_read_their_tables(tmp_path, capsys):
    f = tmp_path / "b.toml"
    f.write_text('[bench]\npreset = "nope"\nruns = 3\n[evaluate]\nsplit = "val"\n')
    assert main(["bench", "--config", str(f)]) == 2  # the file's preset reached bench, which names it
    assert "unknown model preset 'nope'" in capsys.readouterr().err
    assert main(["bench", "--config", str(f), "--preset", "tiny", "--runs", "0"]) == 2  # flags override the file
    assert "--runs must be >= 1" in capsys.readouterr().err
    # evaluate's table becomes its flags' defaults (a failed evaluate writes nothing, so the parse is checked)
    from hypliloc.cli import apply_config_file, build_parser

    parser = build_parser(only="evaluate")
    apply_config_file(parser.subcommands["evaluate"], ["--config", str(f)], "evaluate")
    assert parser.parse_args(["evaluate", "--checkpoint", "c.pt", "--data", "d", "--out", "o"]).split == "val"


def _file_error(tmp_path, capsys, text, command="train", extra=()):
    """Run ``command --config FILE`` with ``text`` as the file: exit 2 and one ``error:`` line, returned."""
    f = tmp_path / "c.toml"
    f.write_text(text)
    argv = [command, "--config", str(f), *extra]
    if command == "train":
        argv += ["--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hypliloc {command}: error: {f}: "), err
    assert "Traceback" not in err[0]
    return err[0]


def test_an_unknown_table_is_named_with_the_nearest(tmp_path, capsys):
    line = _file_error(tmp_path, capsys, "[trian]\nepochs = 1\n")
    assert "unknown table [trian]; did you mean [train]?" in line
    line = _file_error(tmp_path, capsys, "[bench]\nruns = 3\n[evalute]\nsplit = 'val'\n", "bench")
    assert "unknown table [evalute]; did you mean [evaluate]?" in line
    # a table that is a key of a command's table, written at the top
    line = _file_error(tmp_path, capsys, "[model_overrides]\nheads = 4\n")
    assert "unknown table [model_overrides]" in line and "model_overrides is a key of [train]" in line


def test_a_key_outside_any_table_is_an_error(tmp_path, capsys):
    line = _file_error(tmp_path, capsys, "epochs = 1\n[train]\nlr = 0.002\n")
    assert "epochs = 1 is outside any table; put it under [train]" in line
    line = _file_error(tmp_path, capsys, "runs = 3\n", "bench")
    assert "runs = 3 is outside any table; put it under [bench]" in line
    line = _file_error(tmp_path, capsys, "epohcs = 1\n")
    assert "no command has a key 'epohcs'; the nearest is epochs of [train]" in line


def test_an_unknown_key_names_the_nearest_flag(tmp_path, capsys):
    line = _file_error(tmp_path, capsys, "[train]\nepohcs = 1\nbatch-sise = 4\n")
    assert "unknown keys ['epohcs', 'batch-sise']; epohcs: did you mean epochs?; batch-sise: did you mean batch_size?" \
        in line
    line = _file_error(tmp_path, capsys, "[bench]\nrunz = 3\n", "bench")
    assert "runz: did you mean runs?" in line


@pytest.mark.parametrize("text, needle", [
    ("epochs = 1.7", "[train] epochs = 1.7: expected an integer"),
    ("epochs = true", "[train] epochs = True: expected an integer"),
    ('epochs = "5"', "[train] epochs = '5': expected an integer"),
    ('lr = "fast"', "[train] lr = 'fast': expected a number"),
    ('augment = "yes"', "[train] augment = 'yes': expected true or false"),
    ("augment = 1", "[train] augment = 1: expected true or false"),
    ("overwrite = 1", "[train] overwrite = 1: expected true or false"),
    ("out = 3", "[train] out = 3: expected a string"),
])
def test_a_value_of_the_wrong_type_is_one_line(tmp_path, capsys, text, needle):
    assert needle in _file_error(tmp_path, capsys, f"[train]\n{text}\n")


def test_bench_values_are_typed_too(tmp_path, capsys):
    assert "[bench] runs = 2.5: expected an integer" in _file_error(tmp_path, capsys, "[bench]\nruns = 2.5\n", "bench")
    assert "[bench] json = 'no': expected true or false" in _file_error(tmp_path, capsys, '[bench]\njson = "no"\n',
                                                                         "bench")


def test_typed_values_become_the_flags_values(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text("[train]\nlr = 1\nepochs = 2\naugment = false\nno_progress = true\nout = \"o\"\n")
    p = _parser()
    configfile.apply_defaults(p, configfile.load(f)["train"], f, "train")
    args = p.parse_args([])
    cfg = config_from_args(args)
    assert isinstance(cfg.lr, float) and cfg.lr == 1.0  # an integer for a float flag, as --lr 1 gives
    assert (cfg.epochs, cfg.augment, args.no_progress) == (2, False, True)


def test_the_written_evaluate_config_passes_the_checks(tmp_path, capsys, tiny_cache):
    """evaluate's OUT/config.toml (every flag as resolved) is read back under the strict checks: an evaluation
    from it goes as far as the missing checkpoint, not stopped by its own file."""
    from hypliloc import checkpoint as C
    from hypliloc.data.dataset import LidarPoseDataset
    from hypliloc.model import build_model

    checkpoint = tmp_path / "tiny.pt"  # untrained weights of the tiny model, which evaluate on tiny_cache
    C.atomic_save({"format": C.FORMAT, "epoch": 1, "config": {"model": "tiny", "model_overrides": {}},
                   "model": build_model("tiny").state_dict(),
                   "stats": LidarPoseDataset(tiny_cache, "train").stats.to_state()}, checkpoint)
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--data", str(tiny_cache), "--out", str(tmp_path / "e"),
                 "--split", "val", "--batch-size", "8", "--no-plot", "--no-progress"]) == 0
    capsys.readouterr()
    written = tmp_path / "e" / "config.toml"
    checkpoint.rename(tmp_path / "moved.pt")
    assert main(["evaluate", "--config", str(written), "--out", str(tmp_path / "e2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint not found" in err[0] and "tiny.pt" in err[0], err
    assert not (tmp_path / "e2").exists()  # nothing written before the checks
    assert configfile.load(written)["evaluate"]["split"] == "val"


def test_the_config_commands_are_the_cli_modules():
    """configfile names the modules of the commands that take --config itself (it imports nothing of the CLI, so
    the two modules form no circle); they are the modules hypliloc.cli dispatches to."""
    from hypliloc import cli

    assert set(cli.CONFIG_COMMANDS) == set(configfile.CONFIG_COMMANDS)
    for command, module in configfile.CONFIG_COMMANDS.items():
        assert cli.COMMANDS[command][0] == module
