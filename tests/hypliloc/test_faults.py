"""Fault injection into small trainings (issue 31, item 9): SIGKILL at random points between (and in the middle
of) the writes of a run, a full disk (ENOSPC) at random writes, and concurrent writers on one ``--out``.

After every fault: no file is half-written (every checkpoint loads with ``weights_only=True``, every JSON / TOML
file parses, the CSV and JSON-lines logs hold whole rows, except a torn last line where a kill or a full disk met
an append, which the next run drops), no completed epoch or step is lost (``last.pt`` covers every epoch in the
log, steps.csv holds every step ``last.pt`` covers), and the run can go on: ``--resume`` when there is a
``last.pt``, else a fresh start (nothing there that would refuse it; ``--resume`` is one error line). Each chain of
faults then ends where an uninterrupted run ends, bit for bit. Each test prints and checks its number of faults.

The trainings are the fakes of :mod:`tests.hypliloc.fakes` (3 epochs of 4 steps), each forked from one server
process that imported torch and trained once, so that a fault costs a fork, not a Python start-up. A "write" is a
file opened for writing under the run directory (``open``, ``io.open``: pathlib, ``os.fdopen``, csv, numpy,
matplotlib), an ``os.replace`` or an ``os.link`` into it. No file of a run directory is rewritten in place (a
rewrite writes a temporary file renamed over it), so every write can be torn (half the bytes, then the kill or
ENOSPC); the rewrite of steps.csv at a resume is also the subject of its own test
(``test_a_torn_rewrite_of_steps_csv...``).
"""

from __future__ import annotations

import csv
import json
import random
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import pytest

from hypliloc.checkpoint import load_checkpoint

from tests.hypliloc.fakes import assert_same_state

ROOT = Path(__file__).resolve().parents[2]
EPOCHS, STEPS_PER_EPOCH = 3, 4

#: forks one training per "start" request (a JSON line on stdin) with the fault it names and answers the child's
#: pid; on "wait", the child's exit status (negative: the signal that ended it)
SERVER = textwrap.dedent("""
    import builtins, errno, io, json, os, signal, sys, tempfile, time
    sys.path[:0] = [{root!r}, {pkg!r}]
    import torch
    torch.set_num_threads(1)  # a process that forks keeps no thread pool
    torch.set_num_interop_threads(1)
    from hypliloc.cli import guarded
    from tests.hypliloc.fakes import FakeScans, fake_config, run_fake

    with tempfile.TemporaryDirectory() as warm:  # what a first training initialises lazily, done once for all
        saved = os.dup(2)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 2)
        run_fake(fake_config(epochs=1), warm)
        os.dup2(saved, 2)

    class Slow(FakeScans):  # 0.2 s a step: long enough for other writers to meet it
        def __getitem__(self, i):
            time.sleep(0.025)
            return super().__getitem__(i)

    def kill():
        os.kill(os.getpid(), signal.SIGKILL)

    class Torn:  # the first write puts half its bytes on disk, then the process is killed
        def __init__(self, f):
            self._f = f
        def write(self, data):
            self._f.write(data[: len(data) // 2])
            self._f.flush()
            os.fsync(self._f.fileno())
            self.fail()
        def fail(self):
            kill()
        def __enter__(self):
            return self
        def __exit__(self, *exc):
            self._f.close()
            return False
        def __getattr__(self, name):
            return getattr(self._f, name)

    class Full(Torn):  # a full disk: the first write puts half its bytes on disk and fails, as does every later one
        torn = False
        def write(self, data):
            if Full.torn:
                raise OSError(errno.ENOSPC)
            Full.torn = True
            super().write(data)
        def fail(self):
            raise OSError(errno.ENOSPC)  # as injected: errno alone, no text, no file name

    def inject(job):
        root = job["out"]
        at, name, mode_of_fault = job.get("at", -1), job.get("on"), job.get("fault", "kill")
        real_open, real_replace, real_link = builtins.open, os.replace, os.link
        state = {{"count": 0, "pending": False}}

        def due(op, path):  # is this write (op, path) the one to fault?
            path = os.path.abspath(os.fsdecode(path))
            if not path.startswith(root + os.sep):
                return False
            k = state["count"]
            state["count"] += 1
            if name is not None:
                key = f"{{op}}:{{os.path.basename(path)}}"
                state.setdefault(key, 0)
                state[key] += 1
                return f"{{key}}#{{state[key]}}" == name or (key == name and state[key] == 1)
            return k == at or state["pending"]

        def opener(file, mode="r", *a, **kw):
            if not any(c in mode for c in "wax"):
                return real_open(file, mode, *a, **kw)
            path = os.readlink(f"/proc/self/fd/{{file}}") if isinstance(file, int) else os.fsdecode(file)
            if not due("open", path):
                return real_open(file, mode, *a, **kw)
            state["pending"] = False
            if mode_of_fault == "between":
                kill()
            f = real_open(file, mode, *a, **kw)
            return Full(f) if mode_of_fault == "enospc" else Torn(f)

        def renaming(op, dst):  # a kill before the rename / link; a full disk is met by the next file written
            if due(op, dst):
                if mode_of_fault == "enospc":
                    state["pending"] = True
                else:
                    kill()

        def replace(src, dst, *a, **kw):
            renaming("replace", dst)
            return real_replace(src, dst, *a, **kw)

        def link(src, dst, *a, **kw):
            renaming("link", dst)
            return real_link(src, dst, *a, **kw)

        builtins.open = io.open = opener
        os.replace, os.link = replace, link
        return state

    def child(job):
        os.dup2(os.open(job["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        while job.get("go") and not os.path.exists(job["go"]):
            time.sleep(0.005)
        data = {{"train": Slow(32, 0, augment=True), "val": FakeScans(8, 1)}} if job.get("slow") else None
        state = inject(job)
        config = fake_config(epochs={epochs})
        rc = guarded("hypliloc train", lambda _: run_fake(config, job["out"], resume=job.get("resume", False),
                                                           overwrite=job.get("overwrite", False), datasets=data,
                                                           keep_last=job.get("keep_last", 0))[0]["interrupted"],
                     None)
        with open(job["stderr"] + ".writes", "w") as f:
            f.write(str(state["count"]))
        sys.stderr.flush()
        os._exit(rc)

    for line in sys.stdin:
        msg = json.loads(line)
        if msg["op"] == "start":
            pid = os.fork()
            if pid == 0:
                try:
                    child(msg["job"])
                finally:
                    os._exit(70)
            print(json.dumps({{"pid": pid}}), flush=True)
        else:
            _, status = os.waitpid(msg["pid"], 0)
            print(json.dumps({{"code": os.waitstatus_to_exitcode(status)}}), flush=True)
""")


class Server:
    """The fork server. A job is ``out`` and the fault: ``at`` (the index of the write to fault) or ``on``
    (``"op:name"`` or ``"op:name#n"``: the first or ``n``-th ``open`` / ``replace`` / ``link`` of that file), and
    ``fault``: ``"kill"`` (a torn write, or a kill before a replace / link), ``"between"`` (a kill before the
    write) or ``"enospc"`` (a torn write that fails; at a replace / link, the next file written); then
    ``resume``, ``overwrite``, ``keep_last``, ``slow`` (0.2 s a step), ``go`` (wait for that file to exist)."""

    def __init__(self, tmp: Path):
        script = SERVER.format(root=str(ROOT), pkg=str(ROOT / "examples" / "hypliloc"), epochs=EPOCHS)
        self.proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, cwd=ROOT)
        self.tmp, self.jobs = tmp, 0

    def _ask(self, msg: dict) -> dict:
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        assert line, "the fork server ended"
        return json.loads(line)

    def start(self, out: Path, **job) -> tuple[int, Path]:
        self.jobs += 1
        stderr = self.tmp / f"job-{self.jobs}.err"
        job = {k: str(v) if isinstance(v, Path) else v for k, v in job.items()}
        return self._ask({"op": "start", "job": {"out": str(out), "stderr": str(stderr), **job}})["pid"], stderr

    def wait(self, pid: int, stderr: Path) -> tuple[int, str]:
        return self._ask({"op": "wait", "pid": pid})["code"], stderr.read_text()

    def run(self, out: Path, **job) -> tuple[int, str]:
        return self.wait(*self.start(out, **job))

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("jobs"))
    yield s
    s.close()


@pytest.fixture(scope="module")
def reference(server, tmp_path_factory):
    """An uninterrupted run (``keep_last=2``) and the number of writes a run without epoch copies makes."""
    out = tmp_path_factory.mktemp("reference") / "run"
    rc, err = server.run(out, keep_last=2)
    assert rc == 0, err
    pid, stderr = server.start(out.parent / "counted")
    rc, err = server.wait(pid, stderr)
    assert rc == 0, err
    return out, int(Path(f"{stderr}.writes").read_text())


# --- what must hold after every fault ----------------------------------------------------------------------------


def _lines(path: Path, torn_ok: bool) -> list[str]:
    """The whole lines of a log; a last line without its newline only where ``torn_ok`` (and then dropped)."""
    if not path.is_file():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        assert torn_ok, f"{path} ends in a torn line: {text.splitlines()[-1]!r}"
        text = text[: text.rfind("\n") + 1]
    return text.splitlines()


def check_after_fault(out: Path, torn_ok: bool, epochs_seen: int) -> int:
    """No half-written file in ``out``, no completed epoch or step lost (``epochs_seen``: the most epochs that
    ``last.pt`` covered after an earlier fault of this run), a way on; returns the epochs ``last.pt`` covers."""
    for pt in sorted(out.glob("*.pt")):
        load_checkpoint(pt)  # weights_only=True: never torn, never foreign
    for name in ("config.json", "run.json"):
        if (out / name).exists():
            json.loads((out / name).read_text())
    if (out / "config.toml").exists():
        tomllib.loads((out / "config.toml").read_text())
    logged = [json.loads(line)["epoch"] for line in _lines(out / "log.jsonl", torn_ok)]
    assert logged == list(range(1, len(logged) + 1)), logged
    tables = {}
    for name in ("steps.csv", "epochs.csv"):
        rows = list(csv.reader(_lines(out / name, torn_ok)))
        assert all(len(r) == len(rows[0]) for r in rows) and rows.count(rows[0]) == 1 if rows else True, rows
        tables[name] = [dict(zip(rows[0], r)) for r in rows[1:]]
    last = load_checkpoint(out / "last.pt") if (out / "last.pt").exists() else {"epoch": 0, "step": 0}
    done = last["epoch"]
    assert done >= max(logged, default=0) and done >= epochs_seen, (done, logged, epochs_seen)  # no epoch lost
    steps = [int(r["step"]) for r in tables["steps.csv"]]
    assert steps[: last["step"]] == list(range(1, last["step"] + 1)), (last["step"], steps)  # no step lost
    if not done:  # nothing to resume: nothing there may refuse a fresh start ("already holds a run")
        assert not (out / "best.pt").exists() and not logged and not list(out.glob("epoch-*.pt"))
    return done


def check_complete(out: Path, reference: Path, keep_last: int = 0) -> None:
    """``out`` holds the run of ``reference``: the same weights (last, best), every log whole and in order, the
    ``keep_last`` latest epoch copies."""
    assert_same_state(load_checkpoint(out / "last.pt")["model"], load_checkpoint(reference / "last.pt")["model"])
    best, ref_best = load_checkpoint(out / "best.pt"), load_checkpoint(reference / "best.pt")
    assert best["epoch"] == ref_best["epoch"]
    assert_same_state(best["model"], ref_best["model"])
    assert [json.loads(x)["epoch"] for x in _lines(out / "log.jsonl", False)] == list(range(1, EPOCHS + 1))
    steps = list(csv.DictReader(_lines(out / "steps.csv", False)))
    assert [int(r["step"]) for r in steps] == list(range(1, STEPS_PER_EPOCH * EPOCHS + 1))
    epochs = list(csv.DictReader(_lines(out / "epochs.csv", False)))
    assert [int(float(r["epoch"])) for r in epochs] == list(range(1, EPOCHS + 1))
    copies = sorted(p.name for p in out.glob("epoch-*.pt"))
    assert copies == [f"epoch-{e:04d}.pt" for e in range(EPOCHS - keep_last + 1, EPOCHS + 1)], copies
    json.loads((out / "run.json").read_text())
    assert (out / "learning_curve.png").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no lock, no temporary


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if "error:" in line or "Traceback" in line]


def fault_chain(server: Server, out: Path, rng: random.Random, n_writes: int, fault: str, faults: int) -> int:
    """Up to ``faults`` runs of ``out`` in a row, each with ``fault`` at a random write (the first a fresh start,
    each next one ``--resume`` when there is a ``last.pt``, else a fresh start again), then one left alone; the
    checks after each fault. Returns the number of faults that happened (a run may end before its write)."""
    done = seen = hit = 0
    torn = False  # a torn line stays until a run gets as far as dropping it
    for attempt in range(faults + 1):
        job = {} if attempt == faults else {"at": rng.randrange(n_writes), "fault": rng.choice(fault.split("|"))}
        locked = (out / ".lock").exists()
        rc, err = server.run(out, resume=bool(done), **job)
        if locked:  # a killed holder's lock: taken over, with a note naming it
            assert "was left by hypliloc train" in err and "taking it over" in err, err
        if rc == 0:
            return hit
        hit += 1
        if job["fault"] == "enospc":
            lines = _error_lines(err)
            assert rc == 2 and len(lines) == 1, (job, rc, err)
            assert "No space left on device (errno 28, ENOSPC)" in lines[0] and str(out) in lines[0], lines
        else:
            assert rc == -signal.SIGKILL, (job, rc, err)
        torn = torn or job["fault"] != "between"
        done = check_after_fault(out, torn_ok=torn, epochs_seen=seen)
        seen = max(seen, done)
        if not done and attempt == 0:  # nothing to resume: --resume says so in one line
            rc, err = server.run(out, resume=True)
            assert rc == 2 and len(_error_lines(err)) == 1 and "checkpoint not found" in err, err
    raise AssertionError(f"{out}: the run left alone did not complete: {err}")


def _chains(server, reference, tmp_path, seeds, fault: str, faults: int, what: str) -> int:
    ref, n_writes = reference
    total = 0
    for seed in seeds:
        out = tmp_path / f"{what}-{seed}"
        total += fault_chain(server, out, random.Random(seed), n_writes, fault, faults)
        check_complete(out, ref)
    print(f"\n{what}: {total} faults injected over {len(seeds)} seeds ({n_writes} writes a run); every chain "
          f"resumed to the uninterrupted run's weights and logs, no completed epoch lost")
    return total


# --- the faults --------------------------------------------------------------------------------------------------


def test_sigkill_at_random_writes(server, reference, tmp_path):
    """SIGKILL before a write or in the middle of one, up to three times in a row (resumes killed too)."""
    seeds = range(6)
    assert _chains(server, reference, tmp_path, seeds, "between|kill", 3, "SIGKILL") >= len(seeds)


def test_a_full_disk_at_random_writes(server, reference, tmp_path):
    """ENOSPC at a random write (half its bytes on disk), then at a random write of the next run, then room."""
    seeds = range(4)
    assert _chains(server, reference, tmp_path, seeds, "enospc", 2, "ENOSPC") >= len(seeds)


@pytest.mark.benchmark
def test_many_faults(server, reference, tmp_path):
    """The two tests above with 40 seeds each, the second mixing the three faults (4 minutes on 2 cores)."""
    n = _chains(server, reference, tmp_path, range(100, 140), "between|kill", 3, "SIGKILL")
    n += _chains(server, reference, tmp_path, range(200, 240), "enospc|between|kill", 3, "mixed")
    assert n >= 80


def _wait_for(cond, timeout=60.0):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def test_concurrent_writers_are_refused_then_a_killed_run_resumes(server, reference, tmp_path):
    """While a training writes: a fresh start, a --resume and an --overwrite into its --out are each refused
    with one line naming it and change nothing; it is SIGKILLed from outside at a random moment; two resumes
    started together: one continues it, the other is refused; the run ends as an uninterrupted one."""
    ref, _ = reference
    out = tmp_path / "run"
    pid, stderr = server.start(out, slow=True)
    _wait_for(lambda: len(_lines(out / "steps.csv", True)) >= 3)  # the holder is training
    refused = 0
    for extra in ({}, {"resume": True}, {"overwrite": True}):
        rc, err = server.run(out, **extra)
        lines = _error_lines(err)
        assert rc == 2 and len(lines) == 1 and f"{out} is being written by hypliloc train, pid {pid}" in lines[0], \
            (extra, err)
        refused += 1
    time.sleep(random.Random(7).uniform(0.0, 0.5))
    subprocess.run(["kill", "-KILL", str(pid)], check=True)
    rc, _ = server.wait(pid, stderr)
    assert rc == -signal.SIGKILL  # had it ended first, its 3 s of training would be too short for this test
    done = check_after_fault(out, torn_ok=True, epochs_seen=0)
    go = tmp_path / "go"
    started = [server.start(out, resume=bool(done), slow=True, go=go) for _ in range(2)]
    go.touch()
    results = [(server.wait(p, e), p) for p, e in started]
    assert sorted(rc for (rc, _), _ in results) == [0, 2], results
    (_, err), _ = next(r for r in results if r[0][0] == 2)
    winner = next(p for (rc, _), p in results if rc == 0)
    assert len(_error_lines(err)) == 1 and f"pid {winner}" in err, err
    refused += 1
    check_complete(out, ref)
    print(f"\nconcurrent writers: {refused} refused, 1 SIGKILL from outside; the run resumed complete")


# --- a killed run's temporaries, its epoch copy, a rewrite of steps.csv at a resume ------------------------------


@pytest.mark.parametrize("on", ["replace:run.json", "replace:learning_curve.png", "replace:last.pt",
                                "replace:best.pt", "replace:config.json", "replace:config.toml"])
def test_a_killed_runs_temporaries_are_gone_when_the_run_completes(server, reference, tmp_path, on):
    """A kill after a temporary is written, before its rename: the run that completes the directory leaves no
    temporary behind (the run.json staging directory and the curve's are replaced by the next run's, those of
    hypliloc.atomic are removed when the next run takes over the killed run's lock)."""
    out = tmp_path / "run"
    rc, err = server.run(out, on=on)
    assert rc == -signal.SIGKILL, err
    check_after_fault(out, torn_ok=False, epochs_seen=0)
    assert [p.name for p in out.iterdir() if p.name.startswith(".") and p.name != ".lock"]  # the temporary
    rc, err = server.run(out, resume=(out / "last.pt").exists())
    assert rc == 0, err
    check_complete(out, reference[0])  # no temporary left


def test_a_resume_writes_the_epoch_copy_a_kill_kept_from_being_written(server, reference, tmp_path):
    out = tmp_path / "run"
    rc, err = server.run(out, on="link:epoch-0002.pt", keep_last=2)
    assert rc == -signal.SIGKILL, err
    assert check_after_fault(out, torn_ok=False, epochs_seen=0) == 2
    assert sorted(p.name for p in out.glob("epoch-*.pt")) == ["epoch-0001.pt"]
    rc, err = server.run(out, resume=True, keep_last=2)
    assert rc == 0, err
    assert f"note: {out / 'epoch-0002.pt'} written from {out / 'last.pt'}" in err, err
    check_complete(out, reference[0], keep_last=2)  # epoch-0002.pt and epoch-0003.pt


@pytest.mark.parametrize("on, fault", [("open:steps.csv", "kill"), ("open:steps.csv", "enospc"),
                                       ("open:.steps.csv.tmp", "kill"), ("open:.steps.csv.tmp", "enospc"),
                                       ("replace:steps.csv", "kill")])
def test_a_torn_rewrite_of_steps_csv_at_a_resume_loses_no_step(server, reference, tmp_path, on, fault):
    """A resume rewrites steps.csv (the rows of the steps last.pt covers): a kill or a full disk at the resume's
    first write of steps.csv (the old in-place rewrite; now the next step's row), in the temporary of the rewrite,
    or a kill before its rename loses none of those rows, and the next resume completes the run."""
    out = tmp_path / "run"
    rc, err = server.run(out, on="open:steps.csv#6", fault="between")  # killed before step 6's row: in epoch 2
    assert rc == -signal.SIGKILL, err
    assert check_after_fault(out, torn_ok=False, epochs_seen=0) == 1
    rc, err = server.run(out, resume=True, on=on, fault=fault)
    if fault == "kill":
        assert rc == -signal.SIGKILL, err
    else:
        lines = _error_lines(err)
        assert rc == 2 and len(lines) == 1 and "No space left on device (errno 28, ENOSPC)" in lines[0], err
        assert str(out) in lines[0], lines
    check_after_fault(out, torn_ok=True, epochs_seen=1)  # steps 1-4 of epoch 1 must still be there
    rc, err = server.run(out, resume=True)
    assert rc == 0, err
    check_complete(out, reference[0])
