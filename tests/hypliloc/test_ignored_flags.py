"""No flag of ``hypliloc train`` is silently ignored (issue 31, item 5): a ``--preprocess`` setting (or a config file's
``[train.preprocess]`` entry) that the ``--data`` cache fixed otherwise is one error line naming the setting, the
value asked for and the cache's; ``--root`` / ``--cache`` without ``--dataset`` are refused; and what a run records
in config.json / config.toml is the preprocessing of the cache it trained on."""

from __future__ import annotations

import dataclasses
import json
import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import pytest

from hypliloc.cli import main
from hypliloc.config import get_preset
from hypliloc.data import preprocess as pp
from hypliloc.prepare import fit_to_cache
from hypliloc.train import train

#: a short run in this process
FAST = ["--epochs", "1", "--processes", "1", "--amp", "none", "--batch-size", "4", "--eval-batch-size", "4",
        "--no-progress"]


def one_error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("hypliloc train: error: ") and "Traceback" not in err, err
    return err


def test_a_preprocess_setting_the_cache_fixed_otherwise_is_refused(tmp_path, tiny_cache, capsys):
    out = tmp_path / "run"
    err = one_error_line(capsys, ["train", "--data", str(tiny_cache), "--out", str(out), *FAST,
                                  "--preprocess", "num_points=512", "--preprocess", "sampling=random"])
    assert "num_points=512 (the cache has 1024)" in err and str(tiny_cache / "config.json") in err
    assert "sampling" not in err  # the cache's own value: no complaint
    assert not out.exists()


def test_a_config_files_preprocess_table_is_checked_the_same(tmp_path, tiny_cache, capsys):
    f = tmp_path / "c.toml"
    f.write_text(f'[train]\ndata = "{tiny_cache}"\n[train.preprocess]\nheight = 64\ncrop_bottom_half = true\n')
    err = one_error_line(capsys, ["train", "--config", str(f), "--out", str(tmp_path / "run"), *FAST])
    assert "height=64 (the cache has 32), crop_bottom_half=True (the cache has False)" in err


def test_root_or_cache_without_dataset_and_data_with_it_are_refused(tmp_path, tiny_cache, capsys):
    err = one_error_line(capsys, ["train", "--data", str(tiny_cache), "--root", str(tmp_path), "--cache",
                                  str(tmp_path), "--out", str(tmp_path / "run"), *FAST])
    assert "--root and --cache: used only with --dataset" in err
    err = one_error_line(capsys, ["train", "--data", str(tiny_cache), "--dataset", "sim", "--root", str(tmp_path),
                                  "--out", str(tmp_path / "run"), *FAST])
    assert f"--data {tiny_cache} and --dataset sim: give one" in err
    assert not (tmp_path / "run").exists()
    # a --preprocess setting with a --data that is no cache: the missing cache is the error
    err = one_error_line(capsys, ["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"),
                                  "--preprocess", "num_points=512", *FAST])
    assert f"preprocessed cache not found: {tmp_path / 'none'}" in err


def test_the_run_records_the_caches_preprocessing_and_resumes(tmp_path, tiny_cache, capsys):
    # a cache for the tiny model made with FPS, trained with the tiny preset (which asks for random sampling)
    fps = pp.preprocess("sim", tiny_cache.parents[1], cache_dir=tmp_path / "cache",
                        config=dataclasses.replace(pp.PRESETS["tiny"], sampling="fps"), workers=1, progress=False)
    out = tmp_path / "run"
    # a setting equal to the cache's passes
    assert main(["train", "--data", str(fps), "--out", str(out), *FAST, "--epochs", "2", "--preprocess",
                 "num_points=1024"]) == 0
    # the preset's random sampling is recorded as the cache's, the setting given as it was
    assert json.loads((out / "config.json").read_text())["preprocess"] == {"sampling": "fps", "num_points": 1024}
    assert tomllib.loads((out / "config.toml").read_text())["train"]["preprocess"] == {"sampling": "fps",
                                                                                       "num_points": 1024}
    # train() records the same, and a resume of it from the command line (the preset's config again) continues it
    config = get_preset("tiny", processes=1, epochs=2, amp="none", batch_size=4, eval_batch_size=4)
    assert train(config, fps, tmp_path / "api", progress=False, stop_after=1)["epoch"] == 1
    assert json.loads((tmp_path / "api" / "config.json").read_text())["preprocess"] == {"sampling": "fps"}
    assert main(["train", "--data", str(fps), "--out", str(tmp_path / "api"), *FAST, "--epochs", "2",
                 "--resume"]) == 0
    capsys.readouterr()
    # a cache with settings of its own: they are the run's preprocess; a config that describes its cache is kept
    other = pp.preprocess("sim", tiny_cache.parents[1], cache_dir=tmp_path / "cache",
                          config=dataclasses.replace(pp.PRESETS["tiny"], seed=3), workers=1,
                          progress=False)
    result = train(dataclasses.replace(config, epochs=1), other, tmp_path / "seed3", progress=False)
    assert result["epoch"] == 1
    assert json.loads((tmp_path / "seed3" / "config.json").read_text())["preprocess"] == {"sampling": "random",
                                                                                          "seed": 3}
    described = get_preset("tiny", processes=1, epochs=1, preprocess={"sampling": "random", "seed": 3, "height": 32})
    assert fit_to_cache(described, other) == described


@pytest.mark.parametrize("asked", ["num_points=1024", "fov_deg=None"])
def test_settings_equal_to_the_caches_pass_the_check(tiny_cache, asked):
    from hypliloc.config import parse_key_values
    from hypliloc.prepare import check_preprocess_given

    check_preprocess_given(parse_key_values([asked], "--preprocess"), tiny_cache)
