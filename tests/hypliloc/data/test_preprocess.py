import dataclasses
import argparse
import json

import numpy as np
import pytest

from hypliloc.data import preprocess as pp
from hypliloc.data.registry import DATASETS, RunPart, get_dataset
from hypliloc.data.poses import se3_from_xyzrpy
from hypliloc.data.projection import spherical_projection
from hypliloc.data.sampling import farthest_point_sampling

SMALL = pp.PreprocessConfig(num_points=32, height=16, width=64)


@pytest.fixture
def sim_root(tmp_path, write):
    """A simulated-city root: three runs in the Oxford layout and splits.json."""
    root = tmp_path / "city"
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b", "run-c")):
        write.oxford_run(root / run, rng, n_scans=6, n_points=200, t0=1_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a", "run-b"], "val": ["run-c"], "test": ["run-c"]}))
    return root


def test_paper_splits_and_val_fraction():
    ox = get_dataset("oxford").splits("/nonexistent")
    assert [p.run for p in ox["train"]] == [p.run for p in ox["val"]]
    assert ox["train"][0] == RunPart("2019-01-11-14-02-26", 0.0, 0.9)
    assert ox["val"][0] == RunPart("2019-01-11-14-02-26", 0.9, 1.0)
    assert {p.run for p in ox["test"]} == {
        "2019-01-10-11-46-21", "2019-01-15-13-06-37", "2019-01-17-14-03-00", "2019-01-18-14-14-42"
    }  # fmt: skip
    assert not {p.run for p in ox["test"]} & {p.run for p in ox["train"]}
    # 95 scans: train the first 85, val the last 10, nothing lost or shared.
    assert RunPart("r", 0, 0.9).select(95) == slice(0, 85) and RunPart("r", 0.9, 1).select(95) == slice(85, 95)
    vr = get_dataset("vreloc").splits("/nonexistent")
    assert [p.run for p in vr["test"]] == ["seq-05", "seq-06", "seq-07", "seq-14"]
    assert not get_dataset("vreloc").normalise_translation
    assert set(DATASETS) >= {"oxford", "vreloc", "nclt", "sim"}
    with pytest.raises(ValueError, match="unknown dataset 'kitty'"):
        get_dataset("kitty")


def test_sim_splits_json_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="splits.json"):
        get_dataset("sim").splits(tmp_path)
    (tmp_path / "splits.json").write_text('{"train": ["a"], "test": ["b"]}')
    with pytest.raises(ValueError, match="splits.json: expected"):
        get_dataset("sim").splits(tmp_path)
    (tmp_path / "splits.json").write_text('{"train": ["a"], "val": [], "test": ["b"]}')
    (tmp_path / "simulation.json").write_text('{"seed": 0, "complete": false}')
    with pytest.raises(ValueError, match="simulation did not complete"):
        get_dataset("sim").splits(tmp_path)
    (tmp_path / "simulation.json").write_text('{"seed": 0, "complete": true}')
    assert get_dataset("sim").splits(tmp_path)["test"] == (RunPart("b"),)


def test_preprocess_scan_arrays(write):
    pts = write.scan_cloud(np.random.default_rng(1), 300)
    sensor = get_dataset("sim").sensor
    cfg = pp.PreprocessConfig(num_points=50, height=16, width=64, projection="sph+bev", crop_bottom_half=True)
    out = pp.preprocess_scan(pts, cfg, sensor)
    assert out["points"].shape == (50, 3) and out["points"].dtype == np.float32
    assert out["sph"].shape == (8, 64) and out["sph"].dtype == np.uint16 and cfg.image_shape == (8, 64)
    full = spherical_projection(pts, 16, 64, fov_up_deg=10.67, fov_down_deg=-30.67, max_range=100, z_up=False)
    np.testing.assert_array_equal(out["sph"], np.round(full[8:] * 65535).astype(np.uint16))
    assert out["bev"].shape == (256, 256)
    with pytest.raises(ValueError, match="needs an rng"):
        pp.preprocess_scan(pts, pp.PreprocessConfig(sampling="random"), sensor)


def test_config_validation_and_key():
    assert pp.PreprocessConfig().key() == pp.PreprocessConfig().key()
    assert pp.PreprocessConfig().key() != pp.PRESETS["published"].key()
    for bad in (dict(sampling="grid"), dict(projection="rgb"), dict(num_points=0), dict(fov_deg=(-30, 10))):
        with pytest.raises(ValueError):
            pp.PreprocessConfig(**bad)


def test_preprocess_sim_end_to_end_and_resume(sim_root, capsys):
    cache = pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    assert cache.parent == sim_root / "hypliloc_cache" and cache.name.startswith(f"sim-{SMALL.key()}-")
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 12, "val": 6, "test": 6}
    assert manifest["skipped"] == []
    files = sorted((cache / "run-a").glob("*.npz"))
    assert len(files) == 6
    with np.load(files[0]) as data:
        assert data["points"].shape == (32, 3) and data["sph"].shape == (16, 64)
    # Poses: the LiDAR poses of the readers, in the split file.
    from hypliloc.data.oxford import lidar_poses

    ts, poses = lidar_poses(sim_root / "run-a")
    with np.load(cache / "train.npz") as data:
        np.testing.assert_array_equal(data["timestamp"][:6], ts)
        np.testing.assert_allclose(data["pose"][:6], poses)
        train_t = data["pose"][:, :3, 3]
    stats = json.loads((cache / "stats.json").read_text())
    np.testing.assert_allclose(stats["mean"], train_t.mean(0))
    # The fixture's runs go along x (northing) only: constant coordinates keep std 1.
    np.testing.assert_allclose(stats["std"][0], train_t.std(0)[0])
    assert train_t.std(0)[0] > 0.1 and stats["std"][1:] == [1.0, 1.0]
    out = capsys.readouterr().out
    assert "18 processed now, 0 already cached" in out

    mtime = files[0].stat().st_mtime_ns
    files[1].unlink()
    pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    assert "1 processed now, 17 already cached" in capsys.readouterr().out
    assert files[0].stat().st_mtime_ns == mtime and files[1].is_file()


def test_preprocess_bad_scans_raise_or_skip(sim_root, capsys):
    bad = sorted((sim_root / "run-b" / "velodyne_left").glob("*.bin"))
    bad[0].write_bytes(bad[0].read_bytes()[:-5])  # truncated
    bad[1].unlink()  # listed in the timestamps file, missing
    # the missing scan is named (with its download chunk) while the run is indexed, before any scan is read
    with pytest.raises(FileNotFoundError, match=rf"1 of the 6 scans of download chunk 1 are missing \(first: "
                                                rf"{bad[1].stem}\.bin"):
        pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    cache = pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False, skip_bad=True)
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"]["train"] == 10
    reasons = sorted(item["reason"] for item in manifest["skipped"])
    assert len(reasons) == 2 and any("truncated" in r for r in reasons) and any("chunk 1 are missing" in r
                                                                                  for r in reasons)
    bad[1].write_bytes(bad[2].read_bytes())  # back: now the truncated scan stops a strict run
    with pytest.raises(ValueError, match=rf"{bad[0].name}: truncated"):
        pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    out = capsys.readouterr().out
    assert "skipped 2 bad file(s)" in out and bad[0].name in out


def test_preprocess_too_few_points_and_bad_ins(sim_root, write):
    scan = sorted((sim_root / "run-c" / "velodyne_left").glob("*.bin"))[0]
    write.planar_bin(scan, np.ones((5, 4)))
    with pytest.raises(ValueError, match=rf"{scan.name}: cannot sample 32 points from a scan of 5"):
        pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    ins = sim_root / "run-b" / "gps" / "ins.csv"
    ins.write_text("timestamp,northing\n1,2\n")
    with pytest.raises(ValueError, match="wrong header"):
        pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    cache = pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False, skip_bad=True)
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 6, "val": 5, "test": 5}
    assert any("whole run left out" in s["reason"] and s["file"] == "run-b" for s in manifest["skipped"])


def test_skip_bad_drops_only_the_malformed_ins_row(sim_root):
    ins = sim_root / "run-b" / "gps" / "ins.csv"
    lines = ins.read_text().splitlines()
    lines[20] = lines[20].replace(",", ";", 3)  # one malformed row in the middle of the run
    ins.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"ins\.csv: line 21: expected 15 columns"):
        pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    cache = pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False, skip_bad=True)
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"]["train"] == 12  # run-b is kept: 6 + 6 scans
    assert [s["reason"] for s in manifest["skipped"]] == [f"{ins}: line 21: expected 15 columns, got 12"]


def test_scans_next_to_a_not_good_ins_state_are_left_out(sim_root):
    from hypliloc.data.oxford import lidar_poses

    ins = sim_root / "run-a" / "gps" / "ins.csv"
    stamps_all, _ = lidar_poses(sim_root / "run-a")
    lines = ins.read_text().splitlines()
    # INS rows every 20 ms from t0, scans at t0 + 50 ms + k * 100 ms: data row 8 (t0 + 140 ms) brackets scan 1
    lines[8] = lines[8].replace("INS_SOLUTION_GOOD", "INS_HIGH_VARIANCE")
    ins.write_text("\n".join(lines) + "\n")
    stamps, _ = lidar_poses(sim_root / "run-a")
    assert stamps.tolist() == [t for k, t in enumerate(stamps_all.tolist()) if k != 1]
    cache = pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"]["train"] == 11
    assert any("1 scans left out" in n and "INS_HIGH_VARIANCE" in n for n in manifest["notes"])


def test_cache_key_names_the_data_not_the_place(sim_root, tmp_path):
    import shutil

    from hypliloc.data.dataset import LidarPoseDataset

    cache = pp.preprocess("sim", sim_root, config=SMALL, workers=1, progress=False)
    key = pp.cache_key(cache)
    assert len(key) == 12 and LidarPoseDataset(cache, "test").cache_key == key
    assert pp.cache_key(shutil.copytree(cache, tmp_path / "moved")) == key  # a copy is the same data
    other = pp.preprocess("sim", sim_root, config=dataclasses.replace(SMALL, num_points=16), workers=1, progress=False)
    assert pp.cache_key(other) != key
    (sim_root / "splits.json").write_text(json.dumps({"train": ["run-a"], "val": ["run-c"], "test": ["run-c"]}))
    fewer = pp.preprocess("sim", sim_root, cache_dir=tmp_path / "c2", config=SMALL, workers=1, progress=False)
    assert pp.cache_key(fewer) != key  # another training set


def test_preprocess_vreloc_missing_pose(tmp_path, write):
    root = tmp_path / "vreloc"
    rng = np.random.default_rng(3)
    for seq in ("seq-03", "seq-12", "seq-15", "seq-16", "seq-05", "seq-06", "seq-07", "seq-14"):
        for f in range(10):
            write.planar_bin(root / seq / f"frame-{f:06d}.bin", write.scan_cloud(rng, 64) / 10)
            T = se3_from_xyzrpy(0.1 * f, 0.2, 0.0, 0, 0, 0.05 * f)
            (root / seq / f"frame-{f:06d}.pose.txt").write_text(
                "\n".join(",".join(repr(float(v)) for v in row) for row in T) + "\n"
            )
    missing = root / "seq-12" / "frame-000004.pose.txt"
    missing.unlink()
    cfg = pp.PreprocessConfig(num_points=16, height=8, width=32)
    with pytest.raises(FileNotFoundError, match="frame-000004.pose.txt"):
        pp.preprocess("vreloc", root, config=cfg, workers=1, progress=False)
    cache = pp.preprocess("vreloc", root, config=cfg, workers=1, progress=False, skip_bad=True)
    manifest = json.loads((cache / "manifest.json").read_text())
    # Train: 9 of each of the 4 runs' 10 frames, minus the one without a pose (its run has 9 frames: 8 + 1).
    assert manifest["splits"] == {"train": 9 + 8 + 9 + 9, "val": 4, "test": 40}
    assert [s["file"] for s in manifest["skipped"]] == [str(missing)]
    assert json.loads((cache / "stats.json").read_text())["std"] == [1.0, 1.0, 1.0]


def test_preprocess_process_pool_matches_serial(sim_root, tmp_path):
    serial = pp.preprocess("sim", sim_root, cache_dir=tmp_path / "a", config=SMALL, workers=1, progress=False)
    pooled = pp.preprocess("sim", sim_root, cache_dir=tmp_path / "b", config=SMALL, workers=2, progress=False)
    for f in sorted(serial.glob("run-*/*.npz")):
        with np.load(f) as a, np.load(pooled / f.relative_to(serial)) as b:
            np.testing.assert_array_equal(a["points"], b["points"])
            np.testing.assert_array_equal(a["sph"], b["sph"])


def test_cli_arguments(sim_root, tmp_path):
    parser = argparse.ArgumentParser()
    pp.add_arguments(parser)
    args = parser.parse_args(
        ["--dataset", "sim", "--root", str(sim_root), "--cache", str(tmp_path / "c"), "--num-points", "24",
         "--sampling", "random", "--height", "8", "--width", "32", "--projection", "sph+bev", "--bev-height", "16",
         "--bev-width", "16", "--workers", "1", "--no-progress", "--fov", "15", "-25"]
    )  # fmt: skip
    cfg = pp.config_from_args(args)
    got = (cfg.num_points, cfg.sampling, cfg.height, cfg.fov_deg, cfg.projection)
    assert got == (24, "random", 8, (15, -25), "sph+bev")
    assert cfg.width == 32 and cfg.crop_bottom_half is False
    assert pp.run(args) == 0
    assert pp.run(args) == 0  # resumes: the same settings (with a tuple field) match the stored config.json
    (cache,) = (tmp_path / "c").glob(f"sim-{cfg.key()}-*")
    (cache / "run-a" / ".123.9.tmp.npz").write_bytes(b"partial")
    assert pp.run(args) == 0 and not (cache / "run-a" / ".123.9.tmp.npz").exists()
    with np.load(next(cache.glob("run-a/*.npz"))) as data:
        assert data["points"].shape == (24, 3) and data["bev"].shape == (16, 16)
    bad = parser.parse_args(["--dataset", "sim", "--root", str(tmp_path / "none")])
    with pytest.raises(FileNotFoundError, match="none"):  # hypliloc.cli turns it into an error line (test_cli_errors)
        pp.run(bad)


def test_preprocess_oxford_names_suffixes_and_raw_png(tmp_path, write):
    from hypliloc.data.registry import OXFORD_TEST, OXFORD_TRAIN

    root = tmp_path / "oxford"
    rng = np.random.default_rng(4)
    for k, run in enumerate(OXFORD_TRAIN + OXFORD_TEST):
        write.oxford_run(root / f"{run}-radar-oxford-10k", rng, n_scans=10, n_points=80, t0=10**12 + k * 10**8)
    # One test run has raw PNG scans instead of .bin: 32 lasers x 40 columns at 10 m.
    run_dir = root / f"{OXFORD_TEST[0]}-radar-oxford-10k"
    for scan in sorted((run_dir / "velodyne_left").glob("*.bin")):
        write.raw_png(scan.with_suffix(".png"), np.full((32, 40), 5000), np.full((32, 40), 9), 900 * np.arange(40),
                      np.zeros(40))  # fmt: skip
        scan.unlink()
    cfg = pp.PreprocessConfig(num_points=16, height=8, width=32)
    cache = pp.preprocess("oxford", root, config=cfg, workers=1, progress=False)
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 36, "val": 4, "test": 40}
    assert manifest["runs"][:4] == list(OXFORD_TRAIN)
    with np.load(next((cache / OXFORD_TEST[0]).glob("*.npz"))) as data:
        np.testing.assert_allclose(np.hypot(data["points"][:, 0], data["points"][:, 1]).max(), 10.0, atol=1e-3)
    with np.load(cache / "val.npz") as val, np.load(cache / "train.npz") as train:
        # Val is the time-ordered tail of each training run: after every train scan of the same run.
        for r in range(4):
            assert val["timestamp"][val["run"] == r].min() > train["timestamp"][train["run"] == r].max()


def test_preprocess_nclt(tmp_path):
    import struct

    from hypliloc.data.registry import DATASETS

    root = tmp_path / "nclt"
    spec = DATASETS["nclt"]
    rng = np.random.default_rng(5)
    for session in spec.train_runs + spec.test_runs:
        scans = root / session / "velodyne_sync"
        scans.mkdir(parents=True)
        # Ground truth from 1 s to 3 s at 10 Hz along x (one NaN row); scans at 0.5 s (outside) and 1.05 .. 2.85 s.
        gt = [f"{1_000_000 + 100_000 * i},{0.5 * i!r},0.0,0.0,0.0,0.0,0.0" for i in range(21)]
        gt[7] = "1700000,nan,nan,nan,nan,nan,nan"
        (root / session / f"groundtruth_{session}.csv").write_text("\n".join(gt) + "\n")
        for t in [500_000] + [1_050_000 + 200_000 * i for i in range(10)]:
            raw = rng.integers(19000, 21000, size=(50, 3))
            (scans / f"{t}.bin").write_bytes(b"".join(struct.pack("<HHHBB", *p, 7, 1) for p in raw))
    cache = pp.preprocess("nclt", root, config=pp.PreprocessConfig(num_points=8, height=8, width=16), workers=1,
                          progress=False)  # fmt: skip
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 36, "val": 4, "test": 40}
    assert sum("NaN" in n for n in manifest["notes"]) == 8 and sum("outside" in n for n in manifest["notes"]) == 8
    with np.load(cache / "test.npz") as data:
        # 1.05 s: halfway between the 1.0 s (x = 0) and 1.1 s (x = 0.5) samples.
        np.testing.assert_allclose(data["pose"][0, :3, 3], [0.25, 0, 0], atol=1e-12)
        assert data["timestamp"][0] == 1_050_000


def test_fps_pool_samples_spread_points_from_a_seeded_subset():
    """FPS over a random pool: distinct points of the scan, the same for the same seed, FPS-ordered within the pool;
    the key of a config without a pool (in the world rotation frame) is what it was before either field existed."""
    rng = np.random.default_rng(0)
    points = rng.normal(size=(5000, 4)) * 20
    config = pp.PreprocessConfig(num_points=200, height=8, width=32, fps_pool=1000)
    spec = get_dataset("sim").sensor
    a = pp.preprocess_scan(points, config, spec, np.random.default_rng(7))["points"]
    b = pp.preprocess_scan(points, config, spec, np.random.default_rng(7))["points"]
    c = pp.preprocess_scan(points, config, spec, np.random.default_rng(8))["points"]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert len(np.unique(a, axis=0)) == 200
    rows = {tuple(p) for p in points[:, :3].astype(np.float32)}
    assert all(tuple(p) in rows for p in a)
    # the points are the FPS of their pool: their first 50 are the FPS of the 200, from the same start
    np.testing.assert_array_equal(farthest_point_sampling(a, 50), np.arange(50))
    full = pp.preprocess_scan(points, dataclasses.replace(config, fps_pool=None), spec)["points"]
    assert not np.array_equal(a, full)
    with pytest.raises(ValueError, match="fps_pool"):
        pp.PreprocessConfig(num_points=200, fps_pool=100)
    with pytest.raises(ValueError, match="fps_pool needs an rng"):
        pp.preprocess_scan(points, config, spec)
    assert pp.PreprocessConfig(num_points=1024, height=32, width=360, rotation_frame="world").key() == "329ca34341"
    assert pp.PreprocessConfig(num_points=1024, height=32, width=360).key() != "329ca34341"
