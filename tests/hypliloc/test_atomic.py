"""hypliloc.atomic, the one atomic-write rule: a failed write leaves the old file and no temporary, the file is
fsync'ed before its rename and the directory after it, and every place of the package that replaces a file goes
through it (behaviour: a failure at the rename leaves each site's old file; source: no other module renames or
fsyncs a file of its own)."""

from __future__ import annotations

import errno
import json
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

from hypliloc import atomic

PACKAGE = Path(atomic.__file__).resolve().parent


def _dotfiles(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


@pytest.mark.parametrize("form", ["write", "write_named", "fixed temp"])
def test_a_writer_that_fails_midway_leaves_the_old_file_and_no_temporary(tmp_path, form):
    path = tmp_path / "f.txt"
    path.write_text("old\n")

    def half_then_fail(f):
        f.write("new, half of it")
        raise RuntimeError("writer failed")

    def named_half_then_fail(tmp):
        Path(tmp).write_text("new, half of it")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError, match="writer failed"):
        if form == "write":
            atomic.write(path, half_then_fail)
        elif form == "write_named":
            atomic.write_named(path, named_half_then_fail, suffix=".txt")
        else:
            atomic.write(path, half_then_fail, temp=".f.txt.tmp")
    assert path.read_text() == "old\n"
    assert _dotfiles(tmp_path) == [] and atomic.temporaries(tmp_path) == []


@pytest.mark.parametrize("form", ["write", "write_named", "fixed temp"])
def test_a_write_replaces_the_file_whole(tmp_path, form):
    path = tmp_path / "f.txt"
    path.write_text("old\n")
    if form == "write":
        assert atomic.write(path, lambda f: f.write("new\n")) == path
    elif form == "write_named":
        assert atomic.write_named(path, lambda tmp: Path(tmp).write_text("new\n"), suffix=".txt") == path
    else:
        assert atomic.write(path, lambda f: f.write("new\n"), temp=".f.txt.tmp") == path
    assert path.read_text() == "new\n" and _dotfiles(tmp_path) == []


def test_write_named_gives_the_writer_a_name_with_the_suffix(tmp_path):
    seen = []
    atomic.write_named(tmp_path / "a.npz", lambda tmp: (seen.append(tmp), np.savez(tmp, x=np.arange(3))),
                       suffix=".npz")
    assert seen[0].name.startswith(".a.npz.") and seen[0].name.endswith(".tmp.npz") and seen[0].parent == tmp_path
    assert np.load(tmp_path / "a.npz")["x"].tolist() == [0, 1, 2]  # np.savez added no second ".npz"


def test_an_os_error_names_the_target_and_the_old_file_stays(tmp_path, monkeypatch):
    path = tmp_path / "f.txt"
    path.write_text("old\n")

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError) as info:
        atomic.write_text(path, "new\n")
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert path.read_text() == "old\n" and _dotfiles(tmp_path) == []


def test_the_file_is_synced_before_its_rename_and_the_directory_after(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append("fsync dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync file")
        real_fsync(fd)

    def replace(src, dst):
        events.append(f"replace {Path(dst).name}")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    atomic.write(tmp_path / "a.bin", lambda f: f.write(b"x"), binary=True)
    atomic.write_named(tmp_path / "b.txt", lambda tmp: Path(tmp).write_text("y"))
    assert events == ["fsync file", "replace a.bin", "fsync dir", "fsync file", "replace b.txt", "fsync dir"]


def test_a_file_of_a_set_is_renamed_without_fsync_and_the_cache_syncs_before_its_manifest(tmp_path, monkeypatch):
    """``durable=False`` replaces the file whole with no fsync; preprocessing writes its scans so and calls
    ``sync_all`` once, before the stats and the manifest that declare them."""
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(f"replace {Path(b).name}"), real_replace(a, b)))
    (tmp_path / "s.npz").write_bytes(b"old")
    atomic.write(tmp_path / "s.npz", lambda f: f.write(b"new"), binary=True, durable=False)
    assert events == ["replace s.npz"] and (tmp_path / "s.npz").read_bytes() == b"new"
    assert _dotfiles(tmp_path) == []

    import inspect

    from hypliloc.data import preprocess

    source = inspect.getsource(preprocess)
    assert "durable=False" in inspect.getsource(preprocess._replace_npz)
    assert source.index("atomic.sync_all()") < source.index('atomic.write_text(cache / "stats.json"')
    assert source.index("atomic.sync_all()") < source.index('atomic.write_text(cache / "manifest.json"')


def test_a_directory_fsync_the_file_system_refuses_is_skipped_other_errors_raise(tmp_path, monkeypatch):
    real_fsync = os.fsync

    def refusing(code):
        def fsync(fd):
            if stat.S_ISDIR(os.fstat(fd).st_mode):
                raise OSError(code, os.strerror(code))
            real_fsync(fd)
        return fsync

    monkeypatch.setattr(os, "fsync", refusing(errno.EINVAL))
    atomic.write_text(tmp_path / "a.txt", "a")
    assert (tmp_path / "a.txt").read_text() == "a"
    monkeypatch.setattr(os, "fsync", refusing(errno.EIO))
    with pytest.raises(OSError) as info:
        atomic.write_text(tmp_path / "b.txt", "b")
    assert info.value.errno == errno.EIO and info.value.filename == str(tmp_path / "b.txt")


def test_the_new_file_has_the_permissions_of_a_plain_open(tmp_path):
    (tmp_path / "plain.txt").write_text("p")
    atomic.write_text(tmp_path / "atomic.txt", "a")
    mode = [stat.S_IMODE((tmp_path / name).stat().st_mode) for name in ("atomic.txt", "plain.txt")]
    assert mode[0] == mode[1], [oct(m) for m in mode]


def test_a_fixed_temp_must_be_a_dot_file_name(tmp_path):
    for bad in ("f.tmp", "sub/.f.tmp", "../.f.tmp"):
        with pytest.raises(ValueError, match=re.escape(repr(bad))):
            atomic.write_text(tmp_path / "f", "x", temp=bad)
    assert list(tmp_path.iterdir()) == []


def test_temporaries_are_the_dot_files_of_the_naming_rule(tmp_path):
    for name in (".a.pt.1f2e3d4c.tmp", ".steps.csv.tmp", ".123.npz.0a0b0c0d.tmp.npz", ".learning_curve.tmp.png",
                 "a.tmp", ".notes", "keep.csv"):
        (tmp_path / name).write_text("x")
    (tmp_path / ".run.json.tmp").mkdir()  # a directory: not a temporary file
    assert [p.name for p in atomic.temporaries(tmp_path)] == [
        ".123.npz.0a0b0c0d.tmp.npz", ".a.pt.1f2e3d4c.tmp", ".learning_curve.tmp.png", ".steps.csv.tmp"]


# --- every site of the package that replaces a file goes through the helper --------------------------------------


@pytest.fixture
def renames(monkeypatch):
    """The helper's rename fails (a full disk met at the last step): the paths it was asked to replace."""
    seen: list[Path] = []

    def fail(path, tmp, durable):
        seen.append(Path(path))
        assert Path(tmp).is_file() and Path(tmp).parent == Path(path).parent  # the temporary, written, beside it
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic, "_replace", fail)
    return seen


def _site_checkpoint(d: Path) -> Path:
    from hypliloc import checkpoint

    checkpoint.atomic_save({"format": checkpoint.FORMAT, "epoch": 2}, d / "last.pt")
    return d / "last.pt"


def _site_text(d: Path) -> Path:
    from hypliloc import rundir

    rundir.write_text_atomic(d / "config.json", "{}\n")
    return d / "config.json"


def _site_resolved_config(d: Path) -> Path:
    from hypliloc import rundir
    from hypliloc.config import get_preset

    rundir.write_resolved_config(d, get_preset("tiny"), "cache")
    return d / "config.toml"


def _site_evaluate_config(d: Path) -> Path:
    from hypliloc import tomlwriter

    tomlwriter.write(d / "config.toml", {"evaluate": {"split": "val"}})
    return d / "config.toml"


def _site_learning_curve(d: Path) -> Path:
    from hypliloc import rundir

    (d / "log.jsonl").write_text(json.dumps({"epoch": 1, "train": {"loss": 1.0}}) + "\n")
    rundir.write_learning_curve(d / "log.jsonl", d / "learning_curve.png")
    return d / "learning_curve.png"


def _site_epoch_copy(d: Path, monkeypatch) -> Path:
    from hypliloc import rundir

    (d / "last.pt").write_bytes(b"weights")

    def no_links(src, dst):
        raise OSError(errno.EPERM, "no hard links here")

    monkeypatch.setattr(os, "link", no_links)
    rundir.keep_epoch_copies(d, d / "last.pt", 1, keep_last=1)
    return d / "epoch-0001.pt"


def _site_run_json(d: Path) -> Path:
    from hypliloc import provenance

    provenance.write_run_json(d, {"command": ["x"], "started": "now", "git": "none"})
    return d / "run.json"


def _site_precision(d: Path) -> Path:
    from hypliloc import provenance

    provenance.record_precision(d, {"requested": "auto"})
    return d / "run.json"


def _site_scalars(d: Path) -> Path:
    from hypliloc.scalars import ScalarLog

    ScalarLog(d, resume_step=1, tensorboard=False)  # a resume keeps the rows up to step 1: a rewrite
    return d / "steps.csv"


def _site_cache_scan(d: Path) -> Path:
    from hypliloc.data import preprocess

    preprocess._replace_npz(d / "123.npz", {"points": np.zeros((2, 3), np.float32)})
    return d / "123.npz"


def _site_record(d: Path) -> Path:
    from hypliloc import record

    run = d / "run_out"
    for name, src in record.RUN_FILES.items():
        (run / src).parent.mkdir(parents=True, exist_ok=True)
        (run / src).write_text("{}\n" if name.endswith(".json") else "x\n")
    record.write_run_record(run, d, root=d)
    return d / next(iter(record.RUN_FILES))


SITES = {"checkpoint": _site_checkpoint, "rundir text": _site_text, "train config.toml": _site_resolved_config,
         "evaluate config.toml": _site_evaluate_config, "learning curve": _site_learning_curve,
         "epoch copy": _site_epoch_copy, "run.json": _site_run_json, "run.json precision": _site_precision,
         "scalars rewrite": _site_scalars, "cache scan": _site_cache_scan, "record": _site_record}


@pytest.mark.parametrize("site", sorted(SITES))
def test_each_site_replaces_its_file_through_the_helper(tmp_path, monkeypatch, renames, site):
    """The helper's rename fails: each site asked it to replace its file, and that file is as it was."""
    old = {"steps.csv": "step,loss\n1,0.5\n2,0.4\n", "run.json": json.dumps({"command": ["old"]}) + "\n"}
    fill = SITES[site]
    args = (tmp_path, monkeypatch) if fill is _site_epoch_copy else (tmp_path,)
    target_name = {"checkpoint": "last.pt", "rundir text": "config.json", "train config.toml": "config.toml",
                   "evaluate config.toml": "config.toml", "learning curve": "learning_curve.png",
                   "epoch copy": "epoch-0001.pt", "run.json": "run.json", "run.json precision": "run.json",
                   "scalars rewrite": "steps.csv", "cache scan": "123.npz", "record": "metrics.json"}[site]
    before = None if site == "epoch copy" else old.get(target_name, "old content\n")  # a copy is made anew
    if before is not None:
        (tmp_path / target_name).write_text(before)
    with pytest.raises(OSError) as info:
        fill(*args)
    assert info.value.errno == errno.ENOSPC and str(tmp_path / target_name) in str(info.value)
    assert renames == [tmp_path / target_name]
    if before is None:
        assert not (tmp_path / target_name).exists()
    else:
        assert (tmp_path / target_name).read_text() == before
    assert atomic.temporaries(tmp_path) == []


#: the os calls by which a file is replaced or made durable: only the helper makes them (runlock fsyncs its lock
#: file, which it writes in place and never replaces)
_RENAME_OR_SYNC = re.compile(r"\bos\.(replace|rename|fsync)\(|\bshutil\.move\(|\bmkstemp\(")
_ALLOWED = {"atomic.py": {"replace", "fsync"}, "runlock.py": {"fsync"}}


def test_no_other_module_renames_or_syncs_a_file():
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        for n, line in enumerate(path.read_text().splitlines(), 1):
            for m in _RENAME_OR_SYNC.finditer(line):
                call = m.group(1) or m.group(0)
                if call not in _ALLOWED.get(rel, set()):
                    found.setdefault(rel, []).append(f"{n}: {line.strip()}")
    assert found == {}, f"files replaced or synced outside hypliloc.atomic: {found}"


def test_the_former_sites_name_the_helper():
    """Each module that replaces files calls hypliloc.atomic (a source check beside the behaviour above)."""
    calls = re.compile(r"\batomic\.(write|write_text|write_named)\(")
    for rel in ("checkpoint.py", "rundir.py", "scalars.py", "provenance.py", "record.py", "tomlwriter.py",
                "evaluate.py", "data/preprocess.py"):
        assert calls.search((PACKAGE / rel).read_text()), f"{rel} does not write through hypliloc.atomic"


def test_a_checkpoint_written_by_the_helper_loads_weights_only(tmp_path, monkeypatch):
    from hypliloc import checkpoint

    seen = []
    real = torch.load

    def load(*a, **kw):
        seen.append(kw.get("weights_only"))
        return real(*a, **kw)

    monkeypatch.setattr(torch, "load", load)
    checkpoint.atomic_save({"format": checkpoint.FORMAT, "epoch": 4, "w": torch.ones(2)}, tmp_path / "a.pt")
    assert checkpoint.load_checkpoint(tmp_path / "a.pt")["epoch"] == 4 and seen == [True]
