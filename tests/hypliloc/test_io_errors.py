"""A full disk under hypliloc train: each file write of a run fails in turn with ENOSPC (half of its bytes written,
as a real full disk tears a file), and each time the run ends with one error line naming the file and "No space left
on device", after which either ``--resume`` or a fresh start works and ends where an uninterrupted run ends, bit
for bit. Then the same on a real small file system (a tmpfs mounted in a user namespace), where that can be made."""

from __future__ import annotations

import builtins
import csv
import errno
import io
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hypliloc.checkpoint import load_checkpoint
from hypliloc.cli import guarded

from tests.hypliloc.fakes import assert_same_state, fake_config, run_fake

ROOT = Path(__file__).resolve().parents[2]
EPOCHS = 2


class _Full:
    """A file opened for writing whose first write puts half its bytes on disk and then fails with ENOSPC, as
    does every later write (the disk stays full)."""

    def __init__(self, f, injector):
        self._f, self._injector = f, injector

    def write(self, data):
        if not self._injector.hit:
            self._injector.hit = True
            self._f.write(data[: len(data) // 2])
            self._f.flush()
        raise OSError(errno.ENOSPC)  # the injected form: errno given, no text, no file name

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()
        return False

    def __getattr__(self, name):
        return getattr(self._f, name)


class _Injector:
    """Counts the files opened for writing under ``root`` (``open``, ``io.open``: pathlib, ``os.fdopen``, csv,
    numpy, matplotlib) and makes the one with index ``fail_at`` a :class:`_Full`."""

    def __init__(self, root: Path, fail_at: int):
        self.root, self.fail_at, self.count, self.hit, self.failed = str(root), fail_at, 0, False, None
        self.real = builtins.open

    def open(self, file, mode="r", *args, **kw):
        f = self.real(file, mode, *args, **kw)
        if not any(c in mode for c in "wax"):
            return f
        path = os.readlink(f"/proc/self/fd/{file}") if isinstance(file, int) else os.path.abspath(os.fsdecode(file))
        if not path.startswith(self.root):
            return f
        index, self.count = self.count, self.count + 1
        if index != self.fail_at:
            return f
        self.failed = path
        return _Full(f, self)


def _named(path: str, out: Path) -> Path:
    """The file a failed write of ``path`` must be reported as: the target of a temporary file."""
    p = Path(path)
    if p.parent.name.startswith(".run.json."):  # run.json is built in a temporary directory
        return out / "run.json"
    if p.name.startswith(".learning_curve."):
        return out / "learning_curve.png"
    if p.name.startswith(".") and p.name.endswith(".tmp"):  # .last.pt.RANDOM.tmp
        return p.with_name(p.name[1:-len(".tmp")].rsplit(".", 1)[0])
    return p


def _train(out: Path, **kw) -> int:
    return guarded("hypliloc train", lambda _: run_fake(fake_config(epochs=EPOCHS), out, **kw)[0]["interrupted"],
                   None)


def _check_complete(out: Path, reference: Path) -> None:
    """``out`` holds the run of ``reference``: the same final weights, every file in order, nothing left over."""
    assert_same_state(load_checkpoint(out / "last.pt")["model"], load_checkpoint(reference / "last.pt")["model"])
    assert load_checkpoint(out / "best.pt")["epoch"] == load_checkpoint(reference / "best.pt")["epoch"]
    assert_same_state(load_checkpoint(out / "best.pt")["model"], load_checkpoint(reference / "best.pt")["model"])
    assert [json.loads(x)["epoch"] for x in (out / "log.jsonl").read_text().splitlines()] == list(range(1, EPOCHS + 1))
    assert [int(r["step"]) for r in csv.DictReader(open(out / "steps.csv"))] == list(range(1, 4 * EPOCHS + 1))
    rows = (out / "epochs.csv").read_text().splitlines()
    assert rows.count(rows[0]) == 1 and len(rows) == 1 + EPOCHS
    assert [int(float(r["epoch"])) for r in csv.DictReader(open(out / "epochs.csv"))] == list(range(1, EPOCHS + 1))
    json.loads((out / "run.json").read_text())
    assert (out / "learning_curve.png").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no lock, no temporary


def test_enospc_at_every_write_is_one_line_and_leaves_a_run_that_resumes_or_restarts(tmp_path, monkeypatch, capsys):
    reference = tmp_path / "reference"
    counting = _Injector(reference, -1)
    monkeypatch.setattr(builtins, "open", counting.open)
    monkeypatch.setattr(io, "open", counting.open)
    assert _train(reference) == 0
    monkeypatch.undo()
    n_writes = counting.count
    assert n_writes >= 4 + EPOCHS * 8  # start-up files; per epoch 4 steps, last.pt, best.pt, log, epochs.csv, curve
    capsys.readouterr()
    for k in range(n_writes):
        out = tmp_path / f"fail-{k}"
        injector = _Injector(out, k)
        monkeypatch.setattr(builtins, "open", injector.open)
        monkeypatch.setattr(io, "open", injector.open)
        rc = _train(out)
        monkeypatch.undo()
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if "error:" in line]
        assert injector.failed is not None, k
        assert rc == 2 and len(lines) == 1, (k, injector.failed, err)
        expected = _named(injector.failed, out)
        assert f"cannot write {expected}: No space left on device (errno 28, ENOSPC)" in lines[0], (k, lines)
        if (out / "last.pt").exists():
            load_checkpoint(out / "last.pt")  # complete, never torn
            assert _train(out, resume=True) == 0, (k, injector.failed, capsys.readouterr().err)
        else:
            assert _train(out) == 0, (k, injector.failed, capsys.readouterr().err)
        capsys.readouterr()
        _check_complete(out, reference)


def test_a_failed_last_pt_leaves_the_previous_one(tmp_path, monkeypatch, capsys):
    from hypliloc import checkpoint

    out = tmp_path / "run"
    real, calls = checkpoint.torch.save, []

    def save(obj, f, *a, **kw):  # the third torch.save: last.pt of epoch 2 (1: last.pt, 2: best.pt of epoch 1)
        calls.append(obj["epoch"])
        if len(calls) == 3:
            raise OSError(errno.ENOSPC)
        return real(obj, f, *a, **kw)

    monkeypatch.setattr(checkpoint.torch, "save", save)
    assert _train(out) == 2
    assert f"cannot write {out / 'last.pt'}: No space left on device" in capsys.readouterr().err
    assert load_checkpoint(out / "last.pt")["epoch"] == 1
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []


MOUNTED = textwrap.dedent("""
    import sys
    sys.path[:0] = [{root!r}, {pkg!r}]
    from hypliloc.cli import guarded
    from tests.hypliloc.fakes import fake_config, run_fake
    out, resume = sys.argv[1], sys.argv[2] == "resume"
    train = lambda _: run_fake(fake_config(epochs={epochs}), out, resume=resume)[0]["interrupted"]
    sys.exit(guarded("hypliloc train", train, None))
""")


def _in_tmpfs(size_kb: int, mount: Path, out: Path, mode: str, src: Path | None = None) -> subprocess.CompletedProcess:
    """Mount a tmpfs of ``size_kb`` at ``mount`` in a new user + mount namespace (no root needed where the kernel
    allows unprivileged user namespaces), copy ``src`` to ``out`` inside it, train there, copy ``out`` back to
    ``src``."""
    script = mount.parent / "train_here.py"
    script.write_text(MOUNTED.format(root=str(ROOT), pkg=str(ROOT / "examples" / "hypliloc"), epochs=EPOCHS))
    copy_in = f'cp -a "{src}" "{out}" && ' if src is not None and src.exists() else ""
    copy_out = f'; rc=$?; rm -rf "{src}"; cp -a "{out}" "{src}"; exit $rc' if src is not None else ""
    shell = (f'mount -t tmpfs -o size={size_kb}k tmpfs "{mount}" && {copy_in}'
             f'"{sys.executable}" "{script}" "{out}" {mode}{copy_out}')
    return subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", shell],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_a_real_full_tmpfs(tmp_path):
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1): a small file system cannot be mounted without root here")
    probe = tmp_path / "probe"
    probe.mkdir()
    tried = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "mount", "-t", "tmpfs", "-o",
                            "size=64k", "tmpfs", str(probe)], capture_output=True, text=True)
    if tried.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a user namespace here: {tried.stderr.strip()}")
    mount, kept = tmp_path / "mnt", tmp_path / "kept"
    mount.mkdir()
    out = mount / "run"
    # ~10 KiB of start-up files, 39 KB last.pt, 9 KB best.pt, a 96 KB learning curve: 160 KiB fills in epoch 1
    full = _in_tmpfs(160, mount, out, "fresh", src=kept)
    lines = [line for line in full.stderr.splitlines() if "error:" in line]
    assert full.returncode == 2 and len(lines) == 1, full.stderr
    assert "No space left on device (errno 28, ENOSPC)" in lines[0] and str(out) in lines[0]
    mode = "resume" if (kept / "last.pt").exists() else "fresh"
    if mode == "resume":
        load_checkpoint(kept / "last.pt")
    again = _in_tmpfs(4096, mount, out, mode, src=kept)  # the disk made larger: the same directory goes on
    assert again.returncode == 0, again.stderr
    assert [json.loads(x)["epoch"] for x in (kept / "log.jsonl").read_text().splitlines()] == list(range(1, EPOCHS + 1))
    assert [int(r["step"]) for r in csv.DictReader(open(kept / "steps.csv"))] == list(range(1, 4 * EPOCHS + 1))


def test_enospc_at_every_write_of_evaluate_is_one_line_naming_the_file(tmp_path, monkeypatch, capsys):
    from hypliloc import evaluate as E
    from tests.hypliloc.fakes import FakeModel, FakeScans

    trained = tmp_path / "run"
    assert _train(trained) == 0

    def evaluate(out):
        datasets = {"train": FakeScans(32, 0), "test": FakeScans(12, 7)}
        return guarded("hypliloc evaluate", lambda _: E.evaluate(trained / "last.pt", None, out, model=FakeModel(),
                                                               datasets=datasets, verbose=False, amp="none") and 0,
                       None)

    counting = _Injector(tmp_path / "count", -1)
    monkeypatch.setattr(builtins, "open", counting.open)
    monkeypatch.setattr(io, "open", counting.open)
    assert evaluate(tmp_path / "count") == 0
    monkeypatch.undo()
    assert counting.count >= 4  # metrics.json, run.json (twice), predictions.npz, trajectory.png
    capsys.readouterr()
    for k in range(counting.count):
        out = tmp_path / f"e-{k}"
        injector = _Injector(out, k)
        monkeypatch.setattr(builtins, "open", injector.open)
        monkeypatch.setattr(io, "open", injector.open)
        rc = evaluate(out)
        monkeypatch.undo()
        lines = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
        assert injector.failed is not None and rc == 2 and len(lines) == 1, (k, injector.failed, lines)
        assert f"cannot write {_named(injector.failed, out)}: No space left on device" in lines[0], (k, lines)
        assert evaluate(out) == 0 and not (out / ".lock").exists()  # evaluating again writes it whole
        assert json.loads((out / "metrics.json").read_text())["epoch"] == EPOCHS
