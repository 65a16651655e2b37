"""Training loop: exact resume, NaN/Inf guard, checkpoints/logs, config checks (small fake model and dataset).

The fakes here follow the model / data contracts (``model(points, image, bev=None) -> {"t", "q", "heads"}``,
dataset items ``{"points", "image", "t", "q", "timestamp", "run"}`` with ``.stats``) are in tests/hypliloc/fakes.py,
which test_ddp.py and test_evaluate.py use too.
"""

from __future__ import annotations

import json
import os
import signal

import pytest
import torch
from torch.utils.data import DistributedSampler

from hypliloc.checkpoint import load_checkpoint
from hypliloc.train import NonFiniteLossError, effective_batch_size

from tests.hypliloc.fakes import (
    FakeModel,
    FakeScans,
    assert_same_state,
    fake_config,
    fake_datasets,
    run_fake,
)


@pytest.mark.parametrize("num_workers", [0, 1])
def test_resume_continues_exactly(tmp_path, num_workers):
    cfg = fake_config(num_workers=num_workers, schedule="step", step_size=1, gamma=0.5)
    _, model_a, loss_a = run_fake(cfg, tmp_path / "a")
    run_fake(cfg, tmp_path / "b", stop_after=1)
    assert load_checkpoint(tmp_path / "b" / "last.pt")["epoch"] == 1
    _, model_b, loss_b = run_fake(cfg, tmp_path / "b", resume=True)
    assert_same_state(model_a.state_dict(), model_b.state_dict())
    assert_same_state(loss_a.state_dict(), loss_b.state_dict())
    ca, cb = load_checkpoint(tmp_path / "a" / "last.pt"), load_checkpoint(tmp_path / "b" / "last.pt")
    assert ca["step"] == cb["step"] == 2 * (32 // 8)
    assert ca["scheduler"] == cb["scheduler"]
    assert torch.equal(ca["rng"]["torch"], cb["rng"]["torch"])
    log_a = [json.loads(x) for x in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    log_b = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log_b] == [1, 2]
    assert [r["train"]["loss"] for r in log_a] == [r["train"]["loss"] for r in log_b]


def test_training_changes_weights_and_data_order_depends_on_seed(tmp_path):
    _, m1, _ = run_fake(fake_config(seed=1, epochs=1), tmp_path / "s1")
    _, m1b, _ = run_fake(fake_config(seed=1, epochs=1), tmp_path / "s1b")
    _, m2, _ = run_fake(fake_config(seed=2, epochs=1), tmp_path / "s2")
    assert_same_state(m1.state_dict(), m1b.state_dict())
    assert not torch.equal(m1.t_head.weight, m2.t_head.weight)
    init = FakeModel()
    init.load_state_dict(load_checkpoint(tmp_path / "s1" / "last.pt")["model"])
    assert torch.equal(init.t_head.weight, m1.t_head.weight)


def test_outputs_log_best_and_loss_weights_are_optimised(tmp_path):
    cfg = fake_config(epochs=3)
    result, _, loss = run_fake(cfg, tmp_path)
    assert json.loads((tmp_path / "config.json").read_text()) == cfg.to_dict()
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2, 3]
    for r in log:
        assert {"loss", "l_t", "l_q"} <= r["train"].keys() and r["samples_per_s"] > 0
        assert {"t_mean", "t_median", "r_mean", "r_median", "n", "runs"} <= r["val"].keys()
        assert set(r["val"]["runs"]) == {"a", "b"} and set(r["val"]["heads"]) == {"fused"}
    best_epoch = min(log, key=lambda r: r["val"]["t_mean"])["epoch"]
    assert result["best"]["epoch"] == best_epoch
    assert load_checkpoint(tmp_path / "best.pt")["epoch"] == best_epoch
    assert loss.sx.item() != 0.0 and loss.sq.item() != -3.0  # the loss weights are trained too
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporaries


def test_eval_every(tmp_path):
    run_fake(fake_config(epochs=3, eval_every=2), tmp_path)
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert ["val" in r for r in log] == [False, True, True]  # every 2nd epoch and the last


def test_nonfinite_loss_raises_naming_epoch_and_writes_no_checkpoint(tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"epoch 1, batch \d+"):
        run_fake(fake_config(), tmp_path, datasets=fake_datasets(nan_at=5))
    assert not (tmp_path / "last.pt").exists() and not (tmp_path / "best.pt").exists()


def test_nonfinite_loss_skip_counts_batches(tmp_path):
    cfg = fake_config(nonfinite="skip", epochs=1)
    _, model, _ = run_fake(cfg, tmp_path, datasets=fake_datasets(nan_at=5))
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert log[0]["skipped_batches"] == 1
    assert all(torch.isfinite(p).all() for p in model.parameters())
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 32 // 8 - 1


def test_refuses_to_overwrite_and_bad_resume(tmp_path):
    run_fake(fake_config(epochs=1), tmp_path)
    with pytest.raises(FileExistsError, match="last.pt"):
        run_fake(fake_config(epochs=1), tmp_path)
    with pytest.raises(ValueError, match=r"\['lr'\]"):
        run_fake(fake_config(epochs=2, lr=0.5), tmp_path, resume=True)
    with pytest.raises(FileNotFoundError, match="last.pt"):
        run_fake(fake_config(), tmp_path / "empty", resume=True)


def test_bf16_autocast_and_grad_clip_run(tmp_path):
    _, model, _ = run_fake(fake_config(epochs=1, amp="bf16", grad_clip=0.5), tmp_path)
    assert all(p.dtype == torch.float32 and torch.isfinite(p).all() for p in model.parameters())


def test_a_split_smaller_than_the_batch_trains_with_full_smaller_batches(tmp_path, capsys):
    # (the simulator's tiny city has fewer training scans than the tiny preset's batch of 16)
    run_fake(fake_config(batch_size=64, epochs=1), tmp_path, datasets=fake_datasets(n_train=11))
    assert "fewer than batch_size=64: batches of 11" in capsys.readouterr().err
    assert json.loads((tmp_path / "run.json").read_text())["configs"]["batch"] == {"global": 11, "processes": 1}
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 1
    assert effective_batch_size(5, 16, 2) == 4 and effective_batch_size(40, 16, 2) == 16
    with pytest.raises(ValueError, match="fewer than one per process"):
        effective_batch_size(1, 16, 2)


def test_a_run_without_last_pt_is_not_overwritten(tmp_path):
    # a corrupt last.pt deleted by hand: best.pt and log.jsonl of the finished run must survive a fresh start
    run_fake(fake_config(epochs=3), tmp_path)
    best_epoch = load_checkpoint(tmp_path / "best.pt")["epoch"]
    (tmp_path / "last.pt").unlink()
    with pytest.raises(FileExistsError, match=r"already holds a run \(best\.pt, log\.jsonl\)"):
        run_fake(fake_config(epochs=1), tmp_path)
    assert load_checkpoint(tmp_path / "best.pt")["epoch"] == best_epoch
    assert len((tmp_path / "log.jsonl").read_text().splitlines()) == 3
    run_fake(fake_config(epochs=1), tmp_path, overwrite=True)  # explicitly replacing it works
    assert len((tmp_path / "log.jsonl").read_text().splitlines()) == 1
    # a run that stopped before its first checkpoint left only start-up files: a new start reuses the directory
    started = tmp_path / "started"
    started.mkdir()
    for name in ("config.json", "config.toml", "run.json", "steps.csv"):
        (started / name).write_text("from a run killed in its first epoch\n")
    run_fake(fake_config(epochs=1), started)
    assert len((started / "steps.csv").read_text().splitlines()) == 1 + 4  # header + this run's 4 steps only


def _keyed(datasets, key, shift=0.0):
    """The fake splits as if read from the cache ``key`` (its translation mean moved by ``shift``)."""
    for ds in datasets.values():
        ds.cache_key, ds.cache_dir = key, f"/caches/{key}"
        ds.stats = {**ds.stats, "t_mean": [v + shift for v in ds.stats["t_mean"]]}
    return datasets


def test_checkpoint_records_the_cache_and_resume_on_other_data_is_refused(tmp_path):
    cfg = fake_config(epochs=2)
    run_fake(cfg, tmp_path, stop_after=1, datasets=_keyed(fake_datasets(), "aaaa"))
    state = load_checkpoint(tmp_path / "last.pt")
    assert state["data"] == {"cache": "/caches/aaaa", "cache_key": "aaaa"}
    assert state["stats"]["t_mean"].tolist() == [100.0, -50.0, 2.0]
    with pytest.raises(ValueError, match=r"other data: .*trained on cache aaaa .*data given is cache bbbb"):
        run_fake(cfg, tmp_path, resume=True, datasets=_keyed(fake_datasets(), "bbbb", shift=30.0))
    with pytest.raises(ValueError, match=r"other data: .*translation mean"):  # a cache that records no key
        run_fake(cfg, tmp_path, resume=True, datasets=_keyed(fake_datasets(), None, shift=30.0))
    run_fake(cfg, tmp_path, resume=True, datasets=_keyed(fake_datasets(), "aaaa"))
    assert load_checkpoint(tmp_path / "last.pt")["epoch"] == 2


def test_run_json_and_checkpoint_contents(tmp_path):
    cfg = fake_config(epochs=3)
    run_fake(cfg, tmp_path, keep_last=2, datasets=_keyed(fake_datasets(), "aaaa"), command=["hypliloc", "train", "x"])
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["command"] == ["hypliloc", "train", "x"] and run["configs"]["train"] == cfg.to_dict()
    assert run["git"] == "not a git checkout" or len(run["git"]["commit"]) == 40
    assert set(run["versions"]) == {"python", "torch", "numpy", "hypgeo", "hypliloc"} and run["versions"]["torch"]
    assert run["device"] == "cpu" and run["data"]["cache"] == "/caches/aaaa"
    best, last = load_checkpoint(tmp_path / "best.pt"), load_checkpoint(tmp_path / "last.pt")
    assert {"optimizer", "scheduler", "rng"} <= last.keys() and not {"optimizer", "scheduler", "rng"} & best.keys()
    assert {"model", "loss", "config", "stats", "data", "epoch"} <= best.keys()
    assert sorted(p.name for p in tmp_path.glob("epoch-*.pt")) == ["epoch-0002.pt", "epoch-0003.pt"]
    assert load_checkpoint(tmp_path / "epoch-0002.pt")["epoch"] == 2
    # the learning curve is redrawn after each validation, as a PNG
    assert (tmp_path / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class _InterruptingScans(FakeScans):
    """Sends this process SIGINT (a Ctrl-C) when item ``at`` is loaded for the ``nth`` time."""

    def __init__(self, *a, at, nth, **kw):
        super().__init__(*a, **kw)
        self.at, self.nth, self.loads = at, nth, 0

    def __getitem__(self, i):
        if i == self.at:
            self.loads += 1
            if self.loads == self.nth:
                os.kill(os.getpid(), signal.SIGINT)
        return super().__getitem__(i)


def test_ctrl_c_writes_a_resumable_checkpoint_and_resume_continues_exactly(tmp_path, capsys):
    cfg = fake_config(epochs=2, num_workers=0)
    _, model_a, _ = run_fake(cfg, tmp_path / "a")
    order = DistributedSampler(range(32), num_replicas=1, rank=0, shuffle=True, seed=cfg.seed)
    order.set_epoch(1)
    at = list(order)[2 * 8]  # the first item of the third batch of the second epoch (each item loads once an epoch)
    interrupting = {"train": _InterruptingScans(32, 0, augment=True, at=at, nth=2), "val": FakeScans(8, 1)}
    result, _, _ = run_fake(cfg, tmp_path / "b", datasets=interrupting, command=["hypliloc", "train", "--out", "b"])
    err = capsys.readouterr().err
    assert result["interrupted"] and result["epoch"] == 1
    state = load_checkpoint(tmp_path / "b" / "last.pt")
    assert (state["epoch"], state["batch"], state["step"]) == (1, 3, 4 + 3)  # the batch in progress is finished
    assert "interrupted in epoch 2 after 3 batches (step 7)" in err
    assert "resume with: hypliloc train --out b --resume" in err
    _, model_b, _ = run_fake(cfg, tmp_path / "b", resume=True)
    err = capsys.readouterr().err
    assert "1 of 2 epochs done and 3 batches of the next, step 7; continuing at epoch 2, batch 4" in err
    # with the loading in this process (num_workers=0) the resumed run is the uninterrupted one, bit for bit
    assert_same_state(model_a.state_dict(), model_b.state_dict())
    log_a = [json.loads(x) for x in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    log_b = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [r["train"]["loss"] for r in log_a] == pytest.approx([r["train"]["loss"] for r in log_b], rel=1e-12)
    assert len(json.loads((tmp_path / "b" / "run.json").read_text())["resumes"]) == 1


def test_an_interrupted_runs_result_names_only_the_files_it_wrote(tmp_path, capsys):
    # Ctrl-C in the first epoch, before any validation: last.pt is written, best.pt never was (issue 31, item 7)
    cfg = fake_config(epochs=2, num_workers=0)
    order = DistributedSampler(range(32), num_replicas=1, rank=0, shuffle=True, seed=cfg.seed)
    order.set_epoch(0)
    interrupting = {"train": _InterruptingScans(32, 0, augment=True, at=list(order)[8], nth=1), "val": FakeScans(8, 1)}
    result, _, _ = run_fake(cfg, tmp_path, datasets=interrupting)
    assert result["interrupted"] and result["epoch"] == 0
    assert result["last"] == str(tmp_path / "last.pt") and (tmp_path / "last.pt").is_file()
    assert result["best_path"] is None and not (tmp_path / "best.pt").exists()
    assert capsys.readouterr().err.count("Ctrl-C: stopping after this step") == 1


def test_scalar_csv_logs_and_the_epoch_line_without_progress(tmp_path, capsys):
    import csv

    run_fake(fake_config(epochs=3, eval_every=2), tmp_path, stop_after=2)  # progress=False in run_fake
    assert capsys.readouterr().err.count("samples/s") == 2  # one summary line per epoch regardless
    run_fake(fake_config(epochs=3, eval_every=2), tmp_path, resume=True)
    steps = list(csv.DictReader(open(tmp_path / "steps.csv")))
    assert [int(r["step"]) for r in steps] == list(range(1, 13))  # 3 epochs x 4 steps, the resume appended
    assert {"loss", "l_t", "l_q", "lr", "samples_per_s", "epoch", "batch"} <= steps[0].keys()
    epochs = list(csv.DictReader(open(tmp_path / "epochs.csv")))
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [int(float(r["epoch"])) for r in epochs] == [1, 2, 3]
    assert epochs[0]["val/t_mean"] == "" and float(epochs[1]["val/t_mean"]) == log[1]["val"]["t_mean"]
    assert float(epochs[2]["train/loss"]) == log[2]["train"]["loss"]


def test_tensorboard_events_when_the_package_is_there(tmp_path, monkeypatch):
    # a stand-in for torch.utils.tensorboard (the optional package is not installed here): what reaches it
    import sys
    import types

    calls = []

    class Writer:
        def __init__(self, logdir, purge_step=None):
            calls.append(("open", logdir, purge_step))

        def add_scalar(self, tag, value, step):
            calls.append((tag, value, step))

        def close(self):
            calls.append(("close",))

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", types.SimpleNamespace(SummaryWriter=Writer))
    run_fake(fake_config(epochs=1), tmp_path)
    assert calls[0] == ("open", str(tmp_path / "tb"), None) and calls[-1] == ("close",)
    tags = {c[0] for c in calls[1:-1]}
    assert {"step/loss", "step/samples_per_s", "epoch/train/loss", "epoch/val/t_mean"} <= tags
    assert [c[2] for c in calls if c[0] == "step/loss"] == [1, 2, 3, 4]


def test_a_scalar_csv_rewrite_that_fails_leaves_the_file_as_it_was(tmp_path, monkeypatch):
    import csv
    import errno

    from hypliloc import scalars

    log = scalars.ScalarLog(tmp_path, tensorboard=False)
    log.epoch({"epoch": 1, "step": 4, "train": {"loss": 0.5}})
    before = (tmp_path / "epochs.csv").read_text()
    wider = {"epoch": 2, "step": 8, "train": {"loss": 0.4}, "val": {"t_mean": 1.5}}  # a new column: a rewrite

    def full(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), src)

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError, match="No space left on device") as got:
        log.epoch(wider)
    assert got.value.filename == str(tmp_path / "epochs.csv")  # the file, not its temporary
    assert (tmp_path / "epochs.csv").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["epochs.csv"]  # no temporary left
    monkeypatch.undo()
    log.epoch(wider)  # room again: the same row widens the file
    rows = list(csv.DictReader(open(tmp_path / "epochs.csv")))
    assert [(r["epoch"], r["val/t_mean"]) for r in rows] == [("1.0", ""), ("2.0", "1.5")]
