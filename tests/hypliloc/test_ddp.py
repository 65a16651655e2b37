"""Two-process DDP training on CPU (torchrun, gloo): replicas stay identical and match one process.

The child processes load the fakes from fakes.py by path, train, and each writes its final weights; with the
global batch split over two ranks and gradients averaged, the result must equal a single-process run with the same
global batch (same samples per step, same order), up to float summation order.
"""

from __future__ import annotations

import os
import subprocess
import sys
import json
import textwrap
from pathlib import Path

import numpy as np
import torch

from tests.hypliloc import fakes

HERE = Path(__file__).resolve().parent




CHILD = textwrap.dedent(
    """
    import importlib.util, os, sys
    import torch
    import torch.distributed as dist
    torch.set_num_threads(1)
    spec = importlib.util.spec_from_file_location("fakes", sys.argv[1])
    fakes = importlib.util.module_from_spec(spec); spec.loader.exec_module(fakes)
    out = sys.argv[2]
    cfg = fakes.fake_config(epochs=2, batch_size=8)
    _, model, loss = fakes.run_fake(cfg, out, dropout=0.0)
    rank = dist.get_rank()
    # what each replica saw differs (DistributedSampler shards), so equal weights mean gradients were averaged
    torch.save({"model": model.state_dict(), "loss": loss.state_dict(), "world": dist.get_world_size()},
               os.path.join(out, f"rank{rank}.pt"))
    # both ranks reach the teardown together: a rank tearing gloo down while the other still talks to it was seen
    # to abort at exit ("terminate called without an active exception", exit -6) in one full-suite run
    dist.barrier()
    dist.destroy_process_group()
    """
)


def test_two_process_gloo_replicas_in_sync(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(script),
         str(HERE / "fakes.py"), str(out)],
        env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0, r1 = (torch.load(out / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["world"] == r1["world"] == 2
    for part in ("model", "loss"):
        for k in r0[part]:
            assert torch.equal(r0[part][k], r1[part][k]), (part, k)
    # only rank 0 wrote the run's files; it wrote a checkpoint per epoch and a log line per epoch
    assert (out / "last.pt").exists() and len((out / "log.jsonl").read_text().splitlines()) == 2

    _, single, single_loss = fakes.run_fake(fakes.fake_config(epochs=2, batch_size=8), tmp_path / "single", dropout=0.0)
    for k, v in single.state_dict().items():
        torch.testing.assert_close(r0["model"][k], v, rtol=1e-4, atol=1e-5)
    for k, v in single_loss.state_dict().items():
        torch.testing.assert_close(r0["loss"][k], v, rtol=1e-4, atol=1e-5)


PREPARE_CHILD = textwrap.dedent(
    """
    import json, os, sys
    import hypliloc.data.preprocess as pp
    import hypliloc.train as T
    real = pp.preprocess
    def counted(*a, **kw):  # one line per call, in a file per rank
        with open(os.path.join(sys.argv[1], f"calls{os.environ['RANK']}"), "a") as f:
            f.write("preprocess\\n")
        return real(*a, **kw)
    pp.preprocess = counted
    def fake_train(config, data, out, **kw):  # the loop is tested elsewhere: record the cache each rank got
        with open(os.path.join(sys.argv[1], f"data{os.environ['RANK']}"), "w") as f:
            f.write(str(data))
        return {"interrupted": False}
    if __name__ == "__main__":  # the preprocessing workers are spawned: they import this file
        from hypliloc.cli import main
        T.train = fake_train
        sys.exit(main(["train", *sys.argv[2:]], command_line=["python", "-m", "hypliloc.train", *sys.argv[2:]]))
    """
)


def test_torchrun_with_dataset_preprocesses_once(tmp_path):
    from tests.hypliloc.writers import oxford_run

    root = tmp_path / "city"
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b")):
        oxford_run(root / run, rng, n_scans=6, n_points=200, t0=1_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a"], "val": ["run-b"], "test": ["run-b"]}))
    script = tmp_path / "child.py"
    script.write_text(PREPARE_CHILD)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    flags = ["--dataset", "sim", "--root", str(root), "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "o"),
             "--device", "cpu", "--no-progress"]
    for kv in ("num_points=32", "height=16", "width=64"):
        flags += ["--preprocess", kv]
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(script),
         str(tmp_path), *flags],
        env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "calls0").read_text() == "preprocess\n" and not (tmp_path / "calls1").exists()
    assert (tmp_path / "data0").read_text() == (tmp_path / "data1").read_text()
    assert proc.stdout.count("cached in") == 1


NODE_CHILD = textwrap.dedent(
    """
    import importlib.util, os, sys
    import torch
    import torch.distributed as dist
    import hypliloc.data.preprocess as pp
    from hypliloc.prepare import prepare_data_once
    torch.set_num_threads(1)
    real = pp.preprocess
    def counted(*a, **kw):
        with open(os.path.join(sys.argv[2], f"calls{os.environ['RANK']}"), "a") as f:
            f.write("preprocess\\n")
        return real(*a, **kw)
    pp.preprocess = counted
    if __name__ == "__main__":
        spec = importlib.util.spec_from_file_location("fakes", sys.argv[1])
        fakes = importlib.util.module_from_spec(spec); spec.loader.exec_module(fakes)
        out, root = sys.argv[2], sys.argv[3]
        cfg = fakes.fake_config(epochs=2, batch_size=8, preprocess={"num_points": 32, "height": 16, "width": 64},
                                model="tiny")
        cache = prepare_data_once("sim", root, cfg, os.path.join(out, "cache"), progress=False)
        with open(os.path.join(out, f"cache{dist.get_rank()}"), "w") as f:
            f.write(str(cache))
        _, model, loss = fakes.run_fake(cfg, os.path.join(out, "run"), dropout=0.0)
        torch.save({"model": model.state_dict(), "world": dist.get_world_size()},
                   os.path.join(out, f"rank{dist.get_rank()}.pt"))
        dist.destroy_process_group()
    """
)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_nodes_rendezvous_over_tcp(tmp_path):
    """Two torchrun launches (one process each), as on two machines: --nnodes=2, a c10d rendezvous at a TCP
    endpoint on localhost. Rank 0 preprocesses while the other waits, both train in step, rank 0 writes."""
    from tests.hypliloc.writers import oxford_run

    root = tmp_path / "city"
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b")):
        oxford_run(root / run, rng, n_scans=6, n_points=200, t0=1_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a"], "val": ["run-b"], "test": ["run-b"]}))
    script = tmp_path / "node.py"
    script.write_text(NODE_CHILD)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    port = _free_port()
    nodes = [
        subprocess.Popen(
            [sys.executable, "-m", "torch.distributed.run", "--nnodes=2", "--nproc_per_node=1", f"--node_rank={n}",
             "--rdzv_backend=c10d", f"--rdzv_endpoint=127.0.0.1:{port}", "--rdzv_id=hypliloc-test", str(script),
             str(HERE / "fakes.py"), str(tmp_path), str(root)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for n in (0, 1)
    ]
    for node in nodes:
        _, err = node.communicate(timeout=180)
        assert node.returncode == 0, err[-3000:]
    assert sorted(p.name for p in tmp_path.glob("calls*")) == ["calls0"]  # only rank 0 preprocessed
    assert (tmp_path / "calls0").read_text() == "preprocess\n"
    assert (tmp_path / "cache0").read_text() == (tmp_path / "cache1").read_text()
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["world"] == r1["world"] == 2
    for k in r0["model"]:
        assert torch.equal(r0["model"][k], r1["model"][k]), k
    assert (tmp_path / "run" / "last.pt").exists() and len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 2
