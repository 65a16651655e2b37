import json

import numpy as np
import pytest
import torch

from hypliloc.data import preprocess as pp
from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.data.poses import matrix_to_quaternion, quaternion_to_matrix


@pytest.fixture(scope="module")
def cache(tmp_path_factory, write):
    root = tmp_path_factory.mktemp("city")
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b")):
        write.oxford_run(root / run, rng, n_scans=5, n_points=150, t0=2_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a"], "val": ["run-b"], "test": ["run-b"]}))
    config = pp.PreprocessConfig(num_points=40, height=16, width=64, projection="sph+bev", bev_height=32, bev_width=32)
    return pp.preprocess("sim", root, config=config, workers=1, progress=False)


def test_items_shapes_and_targets(cache):
    ds = LidarPoseDataset(cache, "train")
    assert len(ds) == 5 and ds.runs == ("run-a",)
    item = ds[2]
    assert item["points"].shape == (40, 3) and item["points"].dtype == torch.float32
    assert item["image"].shape == (1, 16, 64) and item["image"].dtype == torch.float32
    assert 0 <= float(item["image"].min()) and float(item["image"].max()) <= 1 and float(item["image"].max()) > 0
    assert "bev" not in item
    assert item["timestamp"].dtype == torch.int64 and item["timestamp"].ndim == 0
    assert int(item["timestamp"]) == int(ds.timestamps[2]) and item["run"] == "run-a"
    # Targets: normalised translation and log-quaternion of the pose relative to the reference; both invert to the
    # ground truth.
    np.testing.assert_allclose(ds.stats.denormalise(item["t"].numpy()), ds.translation(2), atol=1e-3)
    R = quaternion_to_matrix(ds.stats.rotation(item["q"].numpy().astype(np.float64)))
    np.testing.assert_allclose(R, ds.poses[2, :3, :3], atol=1e-6)
    with np.load(ds.scan_file(2)) as data:
        np.testing.assert_array_equal(item["points"].numpy(), data["points"])
        np.testing.assert_allclose(item["image"][0].numpy(), data["sph"] / 65535.0, rtol=1e-6)
    assert matrix_to_quaternion(ds.poses[:, :3, :3])[:, 0].min() >= 0
    # The split file's targets are what the items carry.
    with np.load(cache / "train.npz") as split:
        np.testing.assert_allclose(split["t"], ds.stats.normalise(ds.poses[:, :3, 3]), rtol=1e-12)
        np.testing.assert_allclose(split["q"][2], item["q"].numpy(), rtol=1e-6)


def test_denormalise_torch_and_stats(cache):
    ds = LidarPoseDataset(cache, "val")
    t = torch.stack([ds[i]["t"] for i in range(len(ds))])
    back = ds.stats.denormalise(t)
    assert back.dtype == torch.float64
    np.testing.assert_allclose(back.numpy(), ds.poses[:, :3, 3], atol=1e-3)
    stats = json.loads((cache / "stats.json").read_text())
    np.testing.assert_allclose(ds.stats.mean, stats["mean"])


def test_modalities_and_augment(cache):
    both = LidarPoseDataset(cache, "test", modalities=("points", "sph", "bev"))
    item = both[0]
    assert item["image"].shape == (1, 16, 64) and item["bev"].shape == (1, 32, 32)
    bev_only = LidarPoseDataset(cache, "test", modalities=("bev",))[0]
    assert "points" not in bev_only
    torch.testing.assert_close(bev_only["image"], item["bev"])
    torch.manual_seed(0)
    aug = LidarPoseDataset(cache, "test", augment=True)[0]["points"]
    plain = item["points"]
    assert not torch.equal(aug, plain)
    # A permutation: the same rows in another order.
    torch.testing.assert_close(aug[torch.argsort(aug[:, 0])], plain[torch.argsort(plain[:, 0])])


def test_yaw_jitter_keeps_the_world_fixed(cache):
    """A turned scan, placed by its new pose, lands where the original did; its image is the rolled original."""
    from hypliloc.data.projection import spherical_projection

    plain = LidarPoseDataset(cache, "train")
    turned = LidarPoseDataset(cache, "train", augment=True, yaw_jitter_deg=90)
    sensor = json.loads((cache / "manifest.json").read_text())["sensor"]
    torch.manual_seed(3)
    seen = set()
    for i in range(len(plain)):
        a, b = plain[i], turned[i]
        Ra = quaternion_to_matrix(plain.stats.rotation(a["q"].numpy().astype(np.float64)))
        Rb = quaternion_to_matrix(plain.stats.rotation(b["q"].numpy().astype(np.float64)))
        pa, pb = a["points"].numpy().astype(np.float64), b["points"].numpy().astype(np.float64)
        wa = np.sort((pa @ Ra.T).round(3), axis=0)  # order-free: the points are also permuted
        wb = np.sort((pb @ Rb.T).round(3), axis=0)
        np.testing.assert_allclose(wa, wb, atol=2e-3)
        torch.testing.assert_close(a["t"], b["t"])
        # The turn is a whole number of columns: the image is the original rolled, as projecting the turned points.
        angle = np.degrees(np.arctan2(Rb[1, 0], Rb[0, 0]) - np.arctan2(Ra[1, 0], Ra[0, 0]))
        cols = int(round(((angle + 180) % 360 - 180) / turned.column_deg))
        seen.add(cols)
        roll = [k for k in range(64) if torch.equal(torch.roll(a["image"], k, dims=-1), b["image"])]
        assert roll, f"item {i}: the turned image is not a roll of the original"
        kw = dict(fov_up_deg=sensor["fov_up_deg"], fov_down_deg=sensor["fov_down_deg"], max_range=sensor["max_range"],
                  z_up=sensor["z_up"])
        img_a = spherical_projection(pa, 16, 64, **kw) > 0
        img_b = spherical_projection(pb, 16, 64, **kw) > 0
        assert (np.roll(img_a, roll[0], axis=-1) == img_b).mean() > 0.97
    assert len(seen) > 1 and all(abs(c) <= 16 for c in seen)  # 90 deg = 16 columns of 5.625 deg


def test_view_shift_keeps_the_world_fixed(cache):
    """A moved scan, placed by its new pose, lands where the original did: p' = p - d and t' = t + R d, d horizontal
    and within the bound; with a turn as well, the world still stays put."""
    plain = LidarPoseDataset(cache, "train")
    torch.manual_seed(5)
    for kw in ({"view_shift_m": 2.0}, {"view_shift_m": 2.0, "yaw_jitter_deg": 90}):
        moved = LidarPoseDataset(cache, "train", augment=True, **kw)
        for i in range(len(plain)):
            a, b = plain[i], moved[i]
            Ra = quaternion_to_matrix(plain.stats.rotation(a["q"].numpy().astype(np.float64)))
            Rb = quaternion_to_matrix(plain.stats.rotation(b["q"].numpy().astype(np.float64)))
            ta = ds_t(plain, a)
            tb = ds_t(plain, b)
            d = Rb.T @ (tb - ta)  # the move in the (turned) sensor frame
            assert abs(d[2]) < 1e-3 and np.abs(d[:2]).max() <= 2.0 + 1e-3 and np.abs(d[:2]).max() > 1e-3
            wa = np.sort((a["points"].numpy() @ Ra.T + ta).round(2), axis=0)
            wb = np.sort((b["points"].numpy() @ Rb.T + tb).round(2), axis=0)
            np.testing.assert_allclose(wa, wb, atol=0.02)
            assert b["image"].shape == a["image"].shape and not torch.equal(a["image"], b["image"])
    with pytest.raises(ValueError, match="view_shift_m"):
        LidarPoseDataset(cache, "train", view_shift_m=-1)
    with pytest.raises(ValueError, match="BEV"):
        LidarPoseDataset(cache, "train", modalities=("points", "bev"), view_shift_m=1)


def ds_t(ds, item):
    return ds.stats.denormalise(item["t"].numpy().astype(np.float64))


def test_yaw_jitter_rejects_bad_values(cache):
    with pytest.raises(ValueError, match="yaw_jitter_deg"):
        LidarPoseDataset(cache, "train", yaw_jitter_deg=200)
    with pytest.raises(ValueError, match="BEV"):
        LidarPoseDataset(cache, "train", modalities=("points", "bev"), yaw_jitter_deg=10)


def test_dataloader_batches(cache):
    loader = torch.utils.data.DataLoader(LidarPoseDataset(cache, "train"), batch_size=4)
    batch = next(iter(loader))
    assert batch["points"].shape == (4, 40, 3) and batch["image"].shape == (4, 1, 16, 64)
    assert batch["t"].shape == (4, 3) and batch["q"].shape == (4, 3) and batch["timestamp"].shape == (4,)
    assert batch["run"] == ["run-a"] * 4


def test_errors(cache, tmp_path):
    with pytest.raises(ValueError, match="modalities"):
        LidarPoseDataset(cache, "train", modalities=("rgb",))
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        LidarPoseDataset(tmp_path, "train")
    with pytest.raises(FileNotFoundError, match="split 'extra'"):
        LidarPoseDataset(cache, "extra")
    with pytest.raises(IndexError):
        LidarPoseDataset(cache, "train")[5]
