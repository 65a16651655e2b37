"""examples/tree_transformer: the task's labels, the models' parameter budget, and a tiny run of the script."""

import json
import statistics
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "tree_transformer"
sys.path.insert(0, str(EXAMPLE))

import run  # noqa: E402
import tree_transformer.models as models  # noqa: E402
from hypgeo import lorentz  # noqa: E402
from hypgeo.nn import LorentzTransformer  # noqa: E402
from tree_transformer.models import TokenScorer, parameter_count  # noqa: E402
from tree_transformer.task import make_task  # noqa: E402


def test_labels_mark_exactly_the_ancestors_of_the_query_and_splits_are_disjoint():
    task = make_task(depth=6, tokens=8, seed=3)
    assert not set(task.train_queries) & set(task.test_queries)
    gen = np.random.default_rng(0)
    for split, queries in (("train", task.train_queries), ("test", task.test_queries)):
        ids, labels = task.sample(split, 32, gen)
        assert ids.shape == labels.shape == (32, 8)
        for row, lab in zip(ids.numpy(), labels.numpy()):
            assert row[0] in queries and len(set(row)) == 8
            parent, node, ancestors = task.tree.parent, int(row[0]), set()
            while parent[node] >= 0:
                node = int(parent[node])
                ancestors.add(node)
            assert [float(t in ancestors) for t in row] == list(lab)
            assert lab[1:].sum() >= 1


def test_reconstruction_split_uses_every_query_node_for_both():
    held, rec = make_task(depth=6, tokens=8, seed=3), make_task(depth=6, tokens=8, seed=3, split="reconstruction")
    every = np.sort(np.concatenate([held.train_queries, held.test_queries]))
    assert np.array_equal(rec.train_queries, every) and np.array_equal(rec.test_queries, every)
    assert set(every) == set(np.flatnonzero(rec.tree.depth >= 3))


def test_constant_accuracy_is_the_share_of_non_ancestors_in_the_test_batches():
    task = make_task(depth=6, tokens=8)
    args = run.argparse.Namespace(seeds=[0, 1], test_sets=64, batch=16)
    labels = torch.cat([lab[:, 1:] for s in args.seeds for _, lab in run.held_out_batches(task, s, args)])
    assert labels.shape == (2 * 4 * 16, 7)
    assert run.constant_accuracy(task, args) == pytest.approx(1.0 - float(labels.mean()))


@pytest.mark.parametrize("depth", [1, 2])
def test_models_have_the_same_parameters_but_one_temperature_per_layer(depth):
    counts = {m: parameter_count(TokenScorer(m, 63, 8, depth, 2, 16)) for m in ("poincare", "euclidean")}
    assert counts["poincare"] - counts["euclidean"] == depth


def test_tiny_run_writes_one_record_per_run_and_the_table(tmp_path):
    assert run.main(["--tiny", "--seeds", "0", "1", "--dims", "4", "6", "--out", str(tmp_path)]) == 0
    records = json.loads((tmp_path / "results.json").read_text())
    assert len(records) == len(run.CONFIGS) * 2 * 2 and ("lorentz", "float32") in run.CONFIGS
    nodes = make_task(depth=5, tokens=6).tree.n  # the tree of --tiny
    for r in records:
        assert {"model", "precision", "dim", "seed", "metric", "value", "seconds"} <= set(r)
        assert 0.0 <= r["value"] <= 1.0 and r["seconds"] > 0
        assert r["parameters"] == parameter_count(TokenScorer(r["model"], nodes, r["dim"], 2, 2, 2 * r["dim"]))
    assert {(r["model"], r["precision"], r["dim"]) for r in records} == {c + (d,) for c in run.CONFIGS for d in (4, 6)}
    table = (tmp_path / "results.md").read_text()
    assert table.count("\n| ") == 2 * len(run.CONFIGS) + 1  # header and one row per width and configuration
    # Each p is Welch's test of the row's seeds against the Poincare float32 row of the same width.
    for line in table.splitlines()[4:]:
        width, model, precision, _, acc, p, _ = [c.strip() for c in line.strip("|").split("|")]
        if (model, precision) == run.CONFIGS[0]:
            assert p == "-"
            continue
        def summary(m, pr):
            vals = [r["value"] for r in records if (r["model"], r["precision"], r["dim"]) == (m, pr, int(width))]
            return statistics.mean(vals), statistics.stdev(vals), len(vals)
        a, b = summary(model, precision), summary(*run.CONFIGS[0])
        assert acc.startswith(f"{a[0]:.4f}")
        assert p == ("-" if a[1] + b[1] == 0 else f"{run.significance.welch(a, b)[2]:.3f}")


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="tokens"):
        make_task(tokens=2)
    with pytest.raises(ValueError, match="unknown split 'pairs'"):
        make_task(split="pairs")
    with pytest.raises(ValueError, match="unknown model"):
        TokenScorer("klein", 10)



@pytest.mark.parametrize("argv, message", [
    (["--steps", "0"], "error: --steps must be >= 1, got 0"),
    (["--ffn-mult", "0"], "error: --ffn-mult must be >= 1, got 0"),
    (["--dims", "8", "5"], "error: --dims: every width must be a positive multiple of --heads 2, got 5"),
    (["--dims", "0"], "error: --dims: every width must be a positive multiple of --heads 2, got 0"),
])
def test_a_bad_count_exits_with_one_error_line(capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        run.main(argv)
    assert e.value.code == 2 and capsys.readouterr().err.strip().splitlines()[-1].endswith(message)


@pytest.mark.parametrize("depth", [1, 2])
def test_the_lorentz_model_has_dim_plus_ffn_plus_one_parameters_more_per_layer_than_the_euclidean(depth):
    dim, ffn = 8, 16
    lor, euc = (parameter_count(TokenScorer(m, 63, dim, depth, 2, ffn)) for m in ("lorentz", "euclidean"))
    assert lor - euc == depth * (dim + ffn + 1)


def test_the_models_docstring_gives_the_studys_parameter_counts():
    counts = {m: [parameter_count(TokenScorer(m, 511, d, 2, 2, 2 * d)) for d in (4, 8, 16)]
              for m in ("lorentz", "euclidean", "poincare")}
    doc = " ".join(models.__doc__.split())
    more = [str(a - b) for a, b in zip(counts["lorentz"], counts["euclidean"])]
    more_p = [str(a - b) for a, b in zip(counts["lorentz"], counts["poincare"])]
    lor, euc = ([str(n) for n in counts[m]] for m in ("lorentz", "euclidean"))
    assert (f"{more[0]}, {more[1]} and {more[2]} more than the Euclidean model ({more_p[0]}, {more_p[1]} and "
            f"{more_p[2]} more than the Poincare ones) at widths 4, 8 and 16: {lor[0]}, {lor[1]} and {lor[2]} "
            f"against {euc[0]}, {euc[1]} and {euc[2]} (511 nodes)") in doc


def test_the_lorentz_model_encodes_points_of_the_hyperboloid_and_trains():
    torch.manual_seed(0)
    task, gen = make_task(depth=5, tokens=6), np.random.default_rng(0)
    net = TokenScorer("lorentz", task.tree.n, 8, 2, 2, 16)
    assert isinstance(net.encoder, LorentzTransformer) and len(net.encoder.layers) == 2
    seen = []
    net.encoder.register_forward_hook(lambda mod, inp, out: seen.append((inp[0].detach(), out.detach())))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    before = [p.detach().clone() for p in net.parameters()]
    for _ in range(3):
        ids, labels = task.sample("train", 8, gen)
        logits = net(ids)
        assert logits.shape == (8, 6) and logits.dtype == torch.float32 and torch.isfinite(logits).all()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits[:, 1:], labels[:, 1:])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        for name, p in net.named_parameters():  # every parameter gets a finite gradient, not all zero
            assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
        opt.step()
    assert all(not torch.equal(a, b.detach()) for a, b in zip(before, net.parameters()))
    x, y = seen[0]
    assert x.shape == y.shape == (8, 6, 9)  # (B, N, dim + 1): time coordinate first
    for pt in (x, y):  # on the hyperboloid of curvature -1: <p, p>_L = -1
        inner = -pt[..., 0].double() ** 2 + (pt[..., 1:].double() ** 2).sum(-1)
        assert torch.allclose(inner, torch.full_like(inner, -1.0), atol=1e-4)
    # the encoder's input is expmap0 of the embeddings (0, v): logmap0 gives them back
    ids = task.sample("train", 8, np.random.default_rng(0))[0]
    h = net.embed(ids)
    h = torch.cat([h[:, :1] + net.query_flag, h[:, 1:]], dim=1).detach()
    seen.clear()
    net(ids)
    assert torch.allclose(lorentz.logmap0(seen[0][0])[..., 1:], h, atol=1e-5)
    assert torch.equal(lorentz.logmap0(seen[0][0])[..., 0], torch.zeros(8, 6))


def test_the_midpoint_model_uses_midpoint_residuals_and_the_same_parameters():
    add, mid = TokenScorer("poincare", 63, 8, 2, 2, 16), TokenScorer("poincare-midpoint", 63, 8, 2, 2, 16)
    assert {layer.residual.mode for layer in add.encoder.layers} == {"add"}
    assert {layer.residual.mode for layer in mid.encoder.layers} == {"midpoint"}
    assert parameter_count(add) == parameter_count(mid)


def _porcelain(folder: Path) -> str:
    import subprocess
    return subprocess.run(["git", "status", "--porcelain", "--", str(folder)], cwd=folder, capture_output=True,
                          text=True, check=True).stdout


def test_a_tiny_run_leaves_the_committed_results_alone(tmp_path, monkeypatch):
    before = _porcelain(EXAMPLE)
    monkeypatch.setattr(run, "DEFAULT_OUT", tmp_path / "default")
    assert run.main(["--tiny", "--seeds", "0"]) == 0  # no --out: the default folder, not results/
    assert sorted(p.name for p in (tmp_path / "default").iterdir()) == ["results.json", "results.md"]
    assert _porcelain(EXAMPLE) == before


@pytest.mark.parametrize("argv, message", [
    (["--tiny", "--update-committed"], "it does not take --tiny"),
    (["--out", str(EXAMPLE / "results")], "beside the committed record; pass --update-committed to write there"),
    (["--out", str(EXAMPLE / "results" / "reconstruction-seed0")], "pass --update-committed to write there"),
    (["--update-committed", "--out", "/tmp/x"], "--out /tmp/x is not there"),
    (["--update-committed", "--out", str(EXAMPLE / "results" / "results.md")], "exists and is not a folder"),
    (["--lr", "-1"], "error: --lr must be a positive number, got -1.0"),
    (["--depth-tree", "0"], "error: --depth-tree must be >= 3"),
    (["--tokens", "1"], "error: --tokens must be in [4, 2 * --depth-tree + 1 = 17]"),
    (["--tokens", "100"], "got 100"),
    (["--seeds", "0", "0"], "error: --seeds must be distinct non-negative integers"),
])
def test_a_bad_value_is_one_error_line_before_any_work(capsys, monkeypatch, argv, message):
    monkeypatch.setattr(run, "make_task", lambda *a, **k: pytest.fail("loaded the task"))
    with pytest.raises(SystemExit) as e:
        run.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and ": error: " in err[-1] and message in err[-1]
    assert "Traceback" not in "\n".join(err)


def test_ctrl_c_is_one_line_and_keeps_the_finished_runs(tmp_path, monkeypatch, capsys):
    (tmp_path / "results.partial.json").write_text("[]\n")  # left by an earlier run: not this run's
    monkeypatch.setattr(run, "train_one", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
    assert run.main(["--tiny", "--seeds", "0", "--out", str(tmp_path)]) == 130
    assert capsys.readouterr().err.strip().endswith("nothing written (no resume: rerun the command to start over)")
    assert not (tmp_path / "results.partial.json").exists()
    monkeypatch.undo()
    real, calls = run.train_one, []

    def interrupted(*a):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a)

    monkeypatch.setattr(run, "train_one", interrupted)
    assert run.main(["--tiny", "--seeds", "0", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"interrupted after 1 of {len(run.CONFIGS)} runs") and "Traceback" not in "\n".join(err)
    assert len(json.loads((tmp_path / "results.partial.json").read_text())) == 1
    assert not (tmp_path / "results.json").exists()


def test_a_real_ctrl_c_prints_one_line_and_no_traceback(tmp_path):
    import os
    import signal
    import subprocess
    import time

    def restore_sigint():  # a child of a background job may inherit SIGINT ignored
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    out_dir = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, str(EXAMPLE / "run.py"), "--out", str(out_dir), "--dims", "4"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore_sigint)
    deadline = time.monotonic() + 60
    while not out_dir.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)  # the folder appears once main() is past the imports and the checks
    time.sleep(1)  # inside the first training
    os.kill(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted") and "Traceback" not in err
