"""``TrainConfig.processes``: train() spawns local DDP processes itself (hypliloc.launch), as torchrun would."""

from __future__ import annotations

import json

import pytest
import torch

from hypliloc.checkpoint import load_checkpoint
from hypliloc.config import get_preset
from hypliloc.launch import free_port, launch_local
from hypliloc.train import train

FAST = {"epochs": 1, "batch_size": 4, "num_workers": 0, "eval_batch_size": 4, "threads": 1}


def test_two_local_processes_train_write_once_and_resume(tmp_path, tiny_cache):
    config = get_preset("tiny", processes=2, **{**FAST, "epochs": 2})
    out = tmp_path / "run"
    result = train(config, tiny_cache, out, progress=False, stop_after=1)
    assert result["epoch"] == 1 and not result["interrupted"]
    run = json.loads((out / "run.json").read_text())
    assert run["configs"]["batch"] == {"global": 4, "processes": 2}
    assert len((out / "log.jsonl").read_text().splitlines()) == 1
    state = load_checkpoint(out / "last.pt")
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())
    # the run resumes, in two processes again, for its second epoch
    assert train(config, tiny_cache, out, resume=True, progress=False)["epoch"] == 2
    assert len((out / "log.jsonl").read_text().splitlines()) == 2


def test_a_failing_process_raises_its_error_here(tmp_path, tiny_cache):
    config = get_preset("tiny", processes=2, **FAST)
    out = tmp_path / "run"
    train(config, tiny_cache, out, progress=False)
    # rank 0 refuses to overwrite the finished run; the error reaches the caller as the FileExistsError it is
    with pytest.raises(FileExistsError, match="--overwrite"):
        train(config, tiny_cache, out, progress=False)


def test_processes_refuses_what_new_processes_cannot_receive(tmp_path, tiny_cache):
    with pytest.raises(ValueError, match="divisible by processes"):
        train(get_preset("tiny", processes=3, **FAST), tiny_cache, tmp_path / "a", progress=False)
    with pytest.raises(ValueError, match="pass no model"):
        train(get_preset("tiny", processes=2, **FAST), tiny_cache, tmp_path / "b", model=torch.nn.Linear(1, 1))
    with pytest.raises(ValueError, match="processes"):
        get_preset("tiny", processes=0)
    with pytest.raises(ValueError, match="at least 2"):
        launch_local(1, train, {})
    assert 0 < free_port() < 65536


def test_a_cache_of_another_preset_is_refused_before_any_process_starts(tmp_path, tiny_cache, monkeypatch):
    # the paper model on the tiny cache: refused here, before the two processes are spawned, with the command that
    # makes the cache it needs (issue 31, item 7)
    import hypliloc.launch

    def spawned(*a, **kw):
        raise AssertionError("training processes started before the cache was checked")

    monkeypatch.setattr(hypliloc.launch, "launch_local", spawned)
    root = json.loads((tiny_cache / "config.json").read_text())["root"]
    with pytest.raises(ValueError, match="the model takes 4096") as err:
        train(get_preset("paper", processes=2), tiny_cache, tmp_path / "run", progress=False)
    assert str(err.value).endswith(f"; this makes one that fits: hypliloc preprocess --dataset sim --root {root} "
                                   "--preset paper")
    assert not (tmp_path / "run").exists()


def test_ctrl_c_of_two_processes_says_so_once_and_the_result_names_what_exists(tmp_path, tiny_cache):
    # a terminal's Ctrl-C reaches the whole process group: the launcher and both training processes
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hypliloc", "train", "--data", str(tiny_cache), "--out", str(out), "--epochs", "200",
         "--batch-size", "4", "--eval-batch-size", "4", "--eval-every", "1000", "--amp", "none", "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not (out / "steps.csv").is_file() or len((out / "steps.csv").read_text().splitlines()) < 2:
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr
    assert stderr.count("Ctrl-C: stopping after this step") == 1, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["interrupted"] and result["best_path"] is None and not (out / "best.pt").exists()
    assert result["last"] == str(out / "last.pt") and (out / "last.pt").is_file()
