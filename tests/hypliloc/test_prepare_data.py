"""hypliloc.prepare.prepare_data: the cache is sized for the model, its range image over the whole field of view;
``hypliloc preprocess`` then ``hypliloc train`` with no preset fit together."""

import argparse
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from hypliloc.config import PRESETS, get_preset
from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.sim.simulator import SimConfig, simulate
from hypliloc.prepare import prepare_data


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    root = tmp_path_factory.mktemp("city")
    simulate(root, config=SimConfig.tiny(), workers=1, progress=False)
    return root


def _cache(city, **preprocess):
    config = get_preset("tiny", preprocess=preprocess)
    return prepare_data("sim", str(city), config, cache=str(city / "cache"), progress=False)


def test_range_image_spans_the_field_of_view(city):
    cache = _cache(city)
    settings = json.loads((cache / "config.json").read_text())["config"]
    assert settings["num_points"] == 1024 and (settings["height"], settings["width"]) == (32, 360)
    assert settings["crop_bottom_half"] is False
    ds = LidarPoseDataset(cache, "train")
    image = np.stack([ds[i]["image"][0].numpy() for i in range(len(ds))])
    max_range = json.loads((cache / "manifest.json").read_text())["sensor"]["max_range"]
    # The upper rows look above the horizon, out to the buildings; the lower rows meet the ground near the car.
    assert image[:, :8].max() * max_range > 30
    assert (image[:, -8:][image[:, -8:] > 0] * max_range).max() < 16


def test_published_crop_is_an_option(city):
    cache = _cache(city, height=64, crop_bottom_half=True)
    settings = json.loads((cache / "config.json").read_text())["config"]
    assert settings["height"] == 64 and settings["crop_bottom_half"] is True
    ds = LidarPoseDataset(cache, "train")
    image = np.stack([ds[i]["image"][0].numpy() for i in range(len(ds))])
    assert image.shape[1:] == (32, 360)
    max_range = json.loads((cache / "manifest.json").read_text())["sensor"]["max_range"]
    assert (image[image > 0] * max_range).max() < 16  # only beams below -10 deg: the ground (and cars) near the car


def test_the_tiny_city_trains_with_the_tiny_preset_as_is(city, tmp_path, capfd):
    # the tiny city has fewer training scans than the preset's batch of 32: full batches of all of them (rounded
    # down to a multiple of the preset's two processes); the note comes from rank 0's process, hence capfd
    from hypliloc.train import train

    config = get_preset("tiny", epochs=1)  # only the length is cut; batch, processes, workers, threads as the preset
    cache = _cache(city)
    n_train = len(LidarPoseDataset(cache, "train"))
    assert n_train < config.batch_size
    result = train(config, cache, tmp_path / "run", progress=False)
    assert result["epoch"] == 1 and (tmp_path / "run" / "best.pt").exists()
    assert f"batches of {n_train - n_train % config.processes} this run" in capfd.readouterr().err


def test_preprocess_then_train_with_no_preset(city, tmp_path):
    # the two commands as a user types them, with nothing but the paths: both take the default preset, tiny, so the
    # cache fits the model and the whole default run (10 epochs) trains
    def hypliloc(*argv):
        proc = subprocess.run([sys.executable, "-m", "hypliloc", *argv], capture_output=True, text=True,
                              cwd=tmp_path, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc.stdout

    out = hypliloc("preprocess", "--dataset", "sim", "--root", str(city))
    cache = re.search(r"^sim: cached in (.+?): train ", out, re.M).group(1)
    assert json.loads((tmp_path / cache / "config.json").read_text())["config"]["num_points"] == 1024
    result = json.loads(hypliloc("train", "--data", cache, "--out", "run").strip().splitlines()[-1])
    assert result["epoch"] == PRESETS["tiny"].epochs and result["interrupted"] is False
    assert (tmp_path / "run" / "best.pt").exists()
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == json.loads(json.dumps(
        PRESETS["tiny"].to_dict()))


def test_simulate_size_flags():
    from hypliloc.sim import simulator as S

    parser = argparse.ArgumentParser()
    S.add_arguments(parser)
    args = parser.parse_args(["--preset", "small", "--runs", "3", "1", "2", "--scan-interval", "0.25",
                              "--blocks", "5", "4"])
    cfg = S.config_from_args(args)
    assert (cfg.runs, cfg.scan_interval_s, cfg.city.blocks) == ((3, 1, 2), 0.25, (5, 4))
    assert S.config_from_args(parser.parse_args([])) == S.PRESETS["default"]
    assert set(S.PRESETS) == {"tiny", "small", "default"}
    with pytest.raises(ValueError, match="runs"):
        S.config_from_args(parser.parse_args(["--runs", "0", "1", "1"]))


def test_the_preprocess_command_for_a_configuration():
    # hypliloc.data.preprocess.command_for: the preset needing the fewest flags, then a flag per other field; it
    # reads back (config_from_args) as the configuration it was made for
    import dataclasses
    import shlex

    from hypliloc.data import preprocess as pp

    def parsed(command):
        parser = argparse.ArgumentParser()
        pp.add_arguments(parser)
        return pp.config_from_args(parser.parse_args(shlex.split(command)[2:]))

    assert pp.command_for(pp.PRESETS["paper"], "sim", "data/sim") == \
        "hypliloc preprocess --dataset sim --root data/sim --preset paper"
    assert pp.command_for(pp.PRESETS["tiny"], "sim", "data/sim", "data/sim/hypliloc_cache").endswith("--preset tiny")
    assert "--cache 'my caches'" in pp.command_for(pp.PRESETS["tiny"], "sim", "data/sim", "my caches")
    for changes in ({"num_points": 512, "fov_deg": (10.0, -20.0)}, {"projection": "sph+bev", "bev_height": 64},
                    {"crop_bottom_half": True, "height": 64}, {"rotation_frame": "world", "seed": 2}):
        config = dataclasses.replace(pp.PRESETS["tiny"], **changes)
        assert parsed(pp.command_for(config, "sim", "data/sim")) == config, changes
    assert "--preset published" in pp.command_for(pp.PRESETS["published"], "sim", "r")
    # settings no flag gives: no command
    assert pp.command_for(dataclasses.replace(pp.PRESETS["paper"], fps_pool=8192), "sim", "r") is None
