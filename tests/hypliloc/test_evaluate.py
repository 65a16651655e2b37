"""hypliloc.evaluate on a fake model trained for one epoch: metrics.json layout, de-normalisation, baseline, plot;
``hypliloc evaluate`` on the tiny model: every input checked before --out is touched, an earlier evaluation kept
unless --overwrite, non-finite weights named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hypliloc import evaluate as E
from hypliloc import metrics as M
from hypliloc.data import poses
from hypliloc import checkpoint as C
from hypliloc.cli import main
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


def test_non_finite_weights_are_named(trained, tmp_path):
    state = C.load_checkpoint(trained / "last.pt")
    state["model"]["t_head.bias"] = torch.tensor([0.0, float("nan"), float("inf")])
    state["model"]["q_head.bias"][:] = float("nan")  # a later parameter: the first one is named
    C.atomic_save(state, tmp_path / "nan.pt")
    datasets = {"train": fakes.FakeScans(32, 0), "test": fakes.FakeScans(12, 7)}
    with pytest.raises(ValueError, match=r"nan\.pt holds non-finite weights: t_head\.bias has 1 NaN and 1 infinite of "
                                         r"its 3 values"):
        E.evaluate(tmp_path / "nan.pt", None, tmp_path / "e", model=fakes.FakeModel(), datasets=datasets,
                   verbose=False, amp="none")
    assert not (tmp_path / "e").exists()


# --- the command line, on the tiny model and tiny_cache ----------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tiny_cache, tmp_path_factory):
    """A one-epoch training of the tiny preset on tiny_cache (its best.pt evaluates on it)."""
    run = tmp_path_factory.mktemp("tiny") / "run"
    assert main(["train", "--data", str(tiny_cache), "--out", str(run), "--epochs", "1", "--batch-size", "4",
                 "--num-workers", "0", "--no-progress", "--amp", "none"]) == 0
    return run


def _evaluate(checkpoint, data, out, *extra) -> list[str]:
    return ["evaluate", "--checkpoint", str(checkpoint), "--data", str(data), "--out", str(out), "--no-progress",
            "--amp", "none", *extra]


def _one_error(capsys, argv, after=()) -> str:
    """Run the CLI: exit 2, on stderr the lines starting with ``after`` (e.g. the precision decided), then one
    error line, returned."""
    rc = main(argv)
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith(after or "\0")]
    assert rc == 2 and len(err) == 1 and err[0].startswith("hypliloc evaluate: error: "), (rc, err)
    return err[0]


def test_inputs_are_checked_before_out_is_created_or_written(tiny_run, tiny_cache, tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"PK\x03\x04 not a checkpoint")
    state = C.load_checkpoint(tiny_run / "best.pt")
    first = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][first] = torch.full_like(state["model"][first], float("nan"))
    C.atomic_save(state, tmp_path / "nan.pt")
    best = tiny_run / "best.pt"
    cases = [
        (_evaluate(tmp_path / "none.pt", tiny_cache, "OUT"), "none.pt"),
        (_evaluate(junk, tiny_cache, "OUT"), "junk.pt"),
        (_evaluate(best, tmp_path / "no-cache", "OUT"), "no-cache"),
        (_evaluate(best, tmp_path, "OUT"), str(tmp_path)),  # a folder that is no cache
        (_evaluate(tmp_path / "nan.pt", tiny_cache, "OUT"), f"holds non-finite weights: {first} has "),
    ]
    if not torch.cuda.is_available():
        cases.append((_evaluate(best, tiny_cache, "OUT", "--device", "cuda"), "'cuda'"))
    for k, (argv, needle) in enumerate(cases):
        for out in (tmp_path / f"new-{k}", tmp_path / f"empty-{k}"):  # one not there, one there and empty
            if out.name.startswith("empty"):
                out.mkdir()
            line = _one_error(capsys, [str(out) if a == "OUT" else a for a in argv])
            assert needle in line, (needle, line)
            if out.name.startswith("new"):
                assert not out.exists(), line
            else:
                assert list(out.iterdir()) == [], line


def test_a_second_evaluation_is_refused_unless_overwrite(tiny_run, tiny_cache, tmp_path, capsys):
    out = tmp_path / "e"
    assert main(_evaluate(tiny_run / "best.pt", tiny_cache, out)) == 0
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"metrics.json", "config.toml", "run.json", "predictions.npz", "trajectory.png"} <= set(before)
    line = _one_error(capsys, _evaluate(tiny_run / "best.pt", tiny_cache, out, "--split", "val"))
    assert f"{out} already holds an evaluation (metrics.json): pass --overwrite" in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing rewritten, no lock left
    assert main(_evaluate(tiny_run / "best.pt", tiny_cache, out, "--split", "val", "--no-plot", "--overwrite")) == 0
    assert json.loads((out / "metrics.json").read_text())["split"] == "val"
    assert not (out / "trajectory.png").exists()  # the earlier evaluation's figure went with it
    assert "overwrite" not in (out / "config.toml").read_text()  # what this run did, not a setting to repeat


def test_an_evaluation_stopped_before_metrics_json_is_redone_without_overwrite(tiny_run, tiny_cache, tmp_path,
                                                                              capsys, monkeypatch):
    import errno

    from hypliloc import plots

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    out = tmp_path / "e"
    monkeypatch.setattr(plots, "trajectory_figure", full)
    line = _one_error(capsys, _evaluate(tiny_run / "best.pt", tiny_cache, out), after=("precision:",))
    assert f"cannot write {out / 'trajectory.png'}: No space left on device" in line
    assert not (out / "metrics.json").exists()  # written last: the evaluation is not there
    monkeypatch.undo()
    assert main(_evaluate(tiny_run / "best.pt", tiny_cache, out)) == 0
    assert (out / "metrics.json").is_file() and (out / "trajectory.png").is_file()


def test_a_training_run_directory_is_refused(tiny_run, tiny_cache, capsys):
    before = (tiny_run / "run.json").read_bytes(), (tiny_run / "config.toml").read_bytes()
    for extra in ((), ("--overwrite",)):
        line = _one_error(capsys, _evaluate(tiny_run / "best.pt", tiny_cache, tiny_run, *extra))
        assert f"{tiny_run} holds a training run (best.pt, last.pt)" in line
        assert f"another --out (e.g. {tiny_run / 'eval'})" in line
    assert ((tiny_run / "run.json").read_bytes(), (tiny_run / "config.toml").read_bytes()) == before
