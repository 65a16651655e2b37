"""Every user mistake at the ``hypliloc`` command line: one ``error:`` line naming the thing, exit status 2, no
traceback; ``--debug`` lets the exception through."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hypliloc import checkpoint as C
from hypliloc.cli import main
from hypliloc.data import preprocess as pp


def user_error(capsys, argv, *needles):
    """Run the CLI; it must exit 2 with a single ``error:`` line on stderr that contains every needle."""
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith(f"hypliloc {argv[0]}: error: "), err
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    return err[0]


def test_train_errors(capsys, tmp_path, tiny_cache):
    user_error(capsys, ["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")], str(tmp_path / "nope"))
    user_error(capsys, ["train", "--dataset", "sim", "--out", str(tmp_path / "o")], "--dataset needs --root")
    # the paper preset on a cache made for the tiny model: named before any model is built or batch is read
    line = user_error(capsys, ["train", "--data", str(tiny_cache), "--out", str(tmp_path / "o"), "--preset", "paper"],
                      str(tiny_cache), "'paper'", "1024 points per scan, the model takes 4096")
    assert "sph images of 32 x 360, the model takes 32 x 720" in line
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "best.pt").write_bytes(b"")
    user_error(capsys, ["train", "--data", str(tiny_cache), "--out", str(tmp_path / "run")], "already holds a run",
               "--overwrite")
    user_error(capsys, ["train", "--data", str(tiny_cache), "--out", str(tmp_path / "o"), "--device", "cuda"]
               if not torch.cuda.is_available() else
               ["train", "--data", str(tiny_cache), "--out", str(tmp_path / "o"), "--batch-size", "64"],
               "cuda" if not torch.cuda.is_available() else "fewer than one batch")


def _checkpoint(path, model="tiny", overrides=None, **extra):
    config = {"model": model, "model_overrides": overrides or {}}
    C.atomic_save({"format": C.FORMAT, "epoch": 1, "config": config, "model": {}, **extra}, path)
    return path


def test_evaluate_errors(capsys, tmp_path, tiny_cache):
    out = str(tmp_path / "e")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    line = user_error(capsys, ["evaluate", "--checkpoint", str(junk), "--data", str(tiny_cache), "--out", out],
                      "junk.pt", "corrupt")
    assert "weights_only" not in line  # torch's advice to unpickle an untrusted file is not passed on
    user_error(capsys, ["evaluate", "--checkpoint", str(tmp_path / "none.pt"), "--data", str(tiny_cache), "--out", out],
               "none.pt")
    paper = _checkpoint(tmp_path / "paper.pt", model="paper")
    user_error(capsys, ["evaluate", "--checkpoint", str(paper), "--data", str(tiny_cache), "--out", out],
               "paper.pt", str(tiny_cache), "1024 points per scan, the model takes 4096")
    wrong = _checkpoint(tmp_path / "wrong.pt")  # the tiny model named, no weights for it
    user_error(capsys, ["evaluate", "--checkpoint", str(wrong), "--data", str(tiny_cache), "--out", out],
               "wrong.pt", "do not build the network")
    user_error(capsys, ["evaluate", "--checkpoint", str(wrong), "--data", str(tmp_path / "nocache"), "--out", out],
               "nocache")


def test_bench_simulate_preprocess_errors(capsys, tmp_path):
    user_error(capsys, ["bench", "--preset", "nope"], "unknown model preset 'nope'")
    user_error(capsys, ["bench", "--preset", "tiny", "--override", "num_points=-1"], "num_points")
    user_error(capsys, ["bench", "--preset", "tiny", "--runs", "0"], "--runs")
    user_error(capsys, ["simulate", "--out", str(tmp_path / "s"), "--azimuth-res", "7"], "7")
    user_error(capsys, ["preprocess", "--dataset", "sim", "--root", str(tmp_path / "none")], str(tmp_path / "none"))


def test_debug_shows_the_exception(capsys, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope"):
        main(["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--debug"])


def test_a_cache_of_another_preset_suggests_the_preprocess_command_that_fixes_it(capsys, tmp_path, tiny_cache):
    """The default training on a cache preprocessed with other settings: one line, before the preset's two
    training processes start, ending with the ``hypliloc preprocess`` command that makes the cache it needs; that
    command, run as printed, makes it (issue 31, item 7)."""
    import dataclasses
    import shlex
    from pathlib import Path

    root = str(tiny_cache.parents[1])
    assert main(["preprocess", "--dataset", "sim", "--root", root, "--cache", str(tmp_path / "c"), "--width", "720",
                 "--workers", "1", "--no-progress"]) == 0
    wide = next((tmp_path / "c").iterdir())
    capsys.readouterr()
    line = user_error(capsys, ["train", "--data", str(wide), "--out", str(tmp_path / "o")],
                      "sph images of 32 x 720, the model takes 32 x 360")
    command = f"hypliloc preprocess --dataset sim --root {root} --cache {tmp_path / 'c'} --preset tiny"
    assert line.endswith(f"this makes one that fits: {command} (--debug for the traceback)"), line
    assert not (tmp_path / "o").exists()
    assert main([*shlex.split(command)[1:], "--workers", "1", "--no-progress"]) == 0
    made = Path(capsys.readouterr().out.split("cached in ")[1].split(": ")[0])
    settings = json.loads((made / "config.json").read_text())["config"]
    assert settings == json.loads(json.dumps(dataclasses.asdict(pp.PRESETS["tiny"])))


def test_evaluate_on_another_cache_is_refused_then_allowed(capsys, tmp_path, tiny_cache):
    """The real pipeline: a checkpoint of tiny_cache evaluated on a cache whose city lies 30 m further north."""
    import shutil

    from hypliloc.data.dataset import LidarPoseDataset

    root = tmp_path / "moved"
    shutil.copytree(tiny_cache.parent.parent, root, ignore=shutil.ignore_patterns("hypliloc_cache"))
    for ins in root.glob("*/gps/ins.csv"):
        lines = ins.read_text().splitlines()
        rows = [r.split(",") for r in lines[1:]]
        for r in rows:
            r[5] = repr(float(r[5]) + 30.0)
        ins.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    other = pp.preprocess("sim", root, config=pp.PRESETS["tiny"], workers=1, progress=False)
    run = tmp_path / "run"
    assert main(["train", "--data", str(tiny_cache), "--out", str(run), "--epochs", "1", "--batch-size", "4",
                 "--num-workers", "0", "--no-progress"]) == 0
    key, other_key = pp.cache_key(tiny_cache), pp.cache_key(other)
    capsys.readouterr()
    user_error(capsys, ["evaluate", "--checkpoint", str(run / "best.pt"), "--data", str(other), "--out",
                        str(tmp_path / "e")], f"trained on cache {key}", f"cache {other_key}", "--other-data")
    assert main(["evaluate", "--checkpoint", str(run / "best.pt"), "--data", str(other), "--out", str(tmp_path / "e"),
                 "--other-data", "--no-plot", "--no-progress"]) == 0
    metrics = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert (metrics["cache_key"], metrics["trained_on"]) == (other_key, key)
    truth = np.load(tmp_path / "e" / "predictions.npz")["t_gt_m"]
    np.testing.assert_allclose(truth, LidarPoseDataset(other, "test").poses[:, :3, 3])  # the other cache's poses
    assert truth[:, 0].min() > LidarPoseDataset(tiny_cache, "test").poses[:, 0, 3].max()  # 30 m north, not mixed


def test_key_value_mistakes_are_one_line(capsys, tmp_path):
    """--model-overrides / --preprocess / bench --override: an unknown key names the nearest field, a value of the
    wrong type the type wanted; from the command line and from a --config file's tables alike."""
    train = ["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]
    user_error(capsys, train + ["--model-overrides", "nmu_points=512"], "--model-overrides",
               "unknown ModelConfig field 'nmu_points'; did you mean num_points?")
    user_error(capsys, train + ["--model-overrides", "heads=1.5"], "--model-overrides", "heads = 1.5: expected an int")
    user_error(capsys, train + ["--model-overrides", "modalities=3d"], "modalities = '3d': expected a tuple of strings")
    user_error(capsys, train + ["--model-overrides", "sa_radii=(1, 'x')"], "expected a tuple of numbers")
    user_error(capsys, train + ["--preprocess", "samplng=random"],
               "--preprocess", "unknown PreprocessConfig field 'samplng'; did you mean sampling?")
    user_error(capsys, train + ["--preprocess", "crop_bottom_half=yes"],
               "crop_bottom_half = 'yes': expected True or False")
    user_error(capsys, train + ["--preprocess", "fov_deg=(10, 20, 30)"], "expected a tuple of 2 numbers or None")
    user_error(capsys, ["bench", "--override", "nmu_points=512"],
               "unknown ModelConfig field 'nmu_points'; did you mean num_points?")
    user_error(capsys, ["bench", "--override", "heads=1.5"], "heads = 1.5: expected an int")
    user_error(capsys, ["bench", "--override", "heads"], "--override expects KEY=VALUE")
    f = tmp_path / "c.toml"
    f.write_text(f'[train]\ndata = "{tmp_path / "nope"}"\n[train.model_overrides]\nheds = 4\n')
    user_error(capsys, ["train", "--config", str(f), "--out", str(tmp_path / "o")], "[train.model_overrides]",
               "unknown ModelConfig field 'heds'; did you mean heads?")
    f.write_text(f'[train]\ndata = "{tmp_path / "nope"}"\n[train.preprocess]\nheight = 1.5\n')
    user_error(capsys, ["train", "--config", str(f), "--out", str(tmp_path / "o")], "[train.preprocess]",
               "height = 1.5: expected an int")


def test_train_refuses_prefix_centroids_on_shuffled_points(capsys, tmp_path, tiny_cache):
    """Training permutes each scan's points, so prefix centroids would be a new random set every step: refused
    before anything is written; without the augmentation (the points keep their cached order) it is allowed."""
    from hypliloc.config import get_preset
    from hypliloc.train import check_centroids

    out = tmp_path / "o"
    user_error(capsys, ["train", "--data", str(tiny_cache), "--out", str(out), "--model-overrides", "sampling='prefix'"],
               "sampling='prefix'", "augment=True", "sampling='fps'")
    assert not out.exists()
    check_centroids(get_preset("tiny", model_overrides={"sampling": "prefix"}, augment=False))
    check_centroids(get_preset("tiny", model_overrides={"sampling": "prefix", "modalities": ("sph",)}))  # no 3D
    check_centroids(get_preset("tiny"))
