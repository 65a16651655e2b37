"""hypliloc.evaluate on a fake model trained for one epoch: metrics.json layout, de-normalisation, baseline, plot."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hypliloc import evaluate as E
from hypliloc import metrics as M
from hypliloc.data import poses
from tests.hypliloc import fakes







@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    fakes.run_fake(fakes.fake_config(epochs=1), out)
    return out


def test_metrics_json_layout_and_values(trained, tmp_path):
    datasets = {"train": fakes.FakeScans(32, 0), "test": fakes.FakeScans(12, 7)}
    # float32 (amp "none"), as the recomputation below: "auto" picks bfloat16 on a CPU that has it natively
    res = E.evaluate(trained / "last.pt", None, tmp_path, model=fakes.FakeModel(), datasets=datasets, verbose=False,
                     amp="none")
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(res))
    keys = {"t_mean", "t_median", "r_mean", "r_median", "n"}
    assert set(res["runs"]) == {"a", "b"} and all(set(s) == keys for s in res["runs"].values())
    assert set(res["mean"]) == keys and set(res["baseline"]) == keys
    assert res["mean"]["n"] == 12 and res["split"] == "test" and res["epoch"] == 1
    assert [r["threshold"] for r in res["outlier_filter"]["rows"]] == [None, 25, 10, 7, 5, 3, 1]
    assert (tmp_path / "trajectory.png").stat().st_size > 10_000
    assert res["heads"]["fused"] == res["mean"]  # the fake's only head is the answer

    # recompute by hand: de-normalise with the training stats, qexp the log-quaternions
    model = fakes.FakeModel()
    model.load_state_dict(torch.load(trained / "last.pt", weights_only=True)["model"])
    model.eval()
    test = datasets["test"]
    mean, std = np.array(test.stats["t_mean"]), np.array(test.stats["t_std"])
    with torch.no_grad():
        y = model(torch.from_numpy(test.points), torch.from_numpy(test.images))
    t_pred = y["t"].numpy().astype(np.float64) * std + mean
    t_gt = test.t.astype(np.float64) * std + mean
    t_err = np.linalg.norm(t_pred - t_gt, axis=1)
    r_err = poses.rotation_error_deg(poses.qexp(y["q"].numpy()), poses.qexp(test.q))
    assert res["runs"]["a"]["t_mean"] == pytest.approx(t_err[:6].mean(), rel=1e-5)
    assert res["runs"]["b"]["r_median"] == pytest.approx(np.median(r_err[6:]), rel=1e-4, abs=1e-4)
    t_train = datasets["train"].t.astype(np.float64) * std + mean
    base_err = np.linalg.norm(t_gt - t_train.mean(axis=0), axis=1)
    assert res["baseline"]["t_mean"] == pytest.approx((base_err[:6].mean() + base_err[6:].mean()) / 2, rel=1e-9)
    d = M.nearest_distance(t_pred, t_train)
    kept = d < 10
    row10 = next(r for r in res["outlier_filter"]["rows"] if r["threshold"] == 10)
    assert row10["remaining"] == pytest.approx(kept.mean())
    pred = np.load(tmp_path / "predictions.npz")
    np.testing.assert_allclose(pred["t_err"], t_err, rtol=1e-5)

    # retrieval: each test scan takes the training pose whose image (4 x 4 block means) is nearest
    assert set(res["retrieval"]) == keys and set(res["retrieval_runs"]) == {"a", "b"}
    assert "range image" in res["retrieval_descriptor"]
    blocks = lambda ims: ims[:, 0, :4, :4].reshape(len(ims), -1).mean(axis=1, keepdims=True)  # noqa: E731
    near = np.abs(blocks(test.images) - blocks(datasets["train"].images).T).argmin(axis=1)
    ret_err = np.linalg.norm(t_train[near] - t_gt, axis=1)
    assert res["retrieval_runs"]["a"]["t_median"] == pytest.approx(np.median(ret_err[:6]), rel=1e-9)
    assert res["retrieval"]["t_mean"] == pytest.approx((ret_err[:6].mean() + ret_err[6:].mean()) / 2, rel=1e-9)


def test_evaluate_errors(trained, tmp_path):
    with pytest.raises(ValueError, match="split"):
        E.evaluate(trained / "last.pt", None, tmp_path, split="train", model=fakes.FakeModel(), datasets={})
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        E.evaluate(trained / "nope.pt", None, tmp_path, model=fakes.FakeModel(), datasets={})
    with pytest.raises(FileNotFoundError, match="no_cache"):
        E.evaluate(trained / "last.pt", tmp_path / "no_cache", tmp_path, model=fakes.FakeModel())


def _keyed(ds, key, shift):
    ds.cache_key, ds.cache_dir = key, f"/caches/{key}"
    ds.stats = {**ds.stats, "t_mean": [v + shift for v in ds.stats["t_mean"]]}
    return ds


def test_ground_truth_comes_from_the_evaluated_cache(tmp_path):
    # trained on cache "aaaa" (mean 100, -50, 2); evaluated on "bbbb" whose translations are 30 m further north:
    # the ground truth must be that cache's (its normalised targets read with its own statistics)
    run = tmp_path / "run"
    fakes.run_fake(fakes.fake_config(epochs=1), run, datasets={k: _keyed(d, "aaaa", 0.0) for k, d in
                                                                  fakes.fake_datasets().items()})
    other = {"train": _keyed(fakes.FakeScans(32, 0), "bbbb", 30.0), "test": _keyed(fakes.FakeScans(12, 7), "bbbb", 30.0)}
    with pytest.raises(ValueError, match=r"trained on cache aaaa .*cache bbbb .*--other-data"):
        E.evaluate(run / "last.pt", None, tmp_path / "e", model=fakes.FakeModel(), datasets=other, verbose=False)
    res = E.evaluate(run / "last.pt", None, tmp_path / "e", model=fakes.FakeModel(), datasets=other, verbose=False,
                     other_data=True)
    assert (res["cache"], res["cache_key"], res["trained_on"]) == ("/caches/bbbb", "bbbb", "aaaa")
    assert res["checkpoint"] == str((run / "last.pt").resolve())
    prov = json.loads((tmp_path / "e" / "run.json").read_text())
    assert prov["data"]["cache"] == "/caches/bbbb" and prov["configs"]["evaluate"]["other_data"] is True
    test = other["test"]
    t_gt = test.t.astype(np.float64) * np.array(test.stats["t_std"]) + np.array(test.stats["t_mean"])
    np.testing.assert_allclose(np.load(tmp_path / "e" / "predictions.npz")["t_gt_m"], t_gt)
    t_train = other["train"].t * np.array(test.stats["t_std"]) + np.array(test.stats["t_mean"])
    assert res["baseline_pose"]["t"] == pytest.approx(t_train.mean(axis=0).tolist())
    # the same cache evaluates without the flag
    same = {"train": _keyed(fakes.FakeScans(32, 0), "aaaa", 0.0), "test": _keyed(fakes.FakeScans(12, 7), "aaaa", 0.0)}
    E.evaluate(run / "last.pt", None, tmp_path / "s", model=fakes.FakeModel(), datasets=same, verbose=False)
