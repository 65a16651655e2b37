import json

import numpy as np
import pytest
import torch

from hypliloc.data import preprocess as pp
from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.data.poses import matrix_to_quaternion, qexp, quaternion_to_matrix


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
    # Targets: normalised translation and log-quaternion of the pose; both invert to the ground truth.
    np.testing.assert_allclose(ds.stats.denormalise(item["t"].numpy()), ds.translation(2), atol=1e-3)
    R = quaternion_to_matrix(qexp(item["q"].numpy().astype(np.float64)))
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
