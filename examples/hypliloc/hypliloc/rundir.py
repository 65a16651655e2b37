"""The output directory of a training run: claiming it, the files written at its start, and those kept per epoch.

A run directory holds the files listed in :mod:`hypliloc.train`'s docstring. A fresh run refuses a directory that
holds a run (:func:`claim_run_dir`) unless asked to replace it; a resumed one keeps the epochs its ``last.pt``
covers (:func:`truncate_log`).

Every write here raises :class:`hypliloc.runlock.WriteError` naming its file when it fails (a full disk), and the
files a resume reads are replaced whole by :mod:`hypliloc.atomic`'s rule (a temporary file in the directory,
fsync'ed, renamed over the file, the directory fsync'ed): config.json, config.toml, run.json, the learning curve,
the epoch copies and a truncated log.jsonl. A log line or CSV row torn by a failed append is dropped when the run
resumes (:func:`truncate_log`, :func:`drop_torn_tail`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import shutil
import sys
from pathlib import Path

from hypliloc import atomic, provenance
from hypliloc.config import TrainConfig
from hypliloc.runlock import writing

__all__ = ["RESULT_FILES", "RUN_FILES", "claim_run_dir", "truncate_log", "epoch_copy", "keep_epoch_copies",
           "write_provenance", "write_resolved_config", "write_learning_curve", "epoch_summary", "resume_hint",
           "write_text_atomic", "drop_torn_tail", "append_line", "last_value"]


#: what a run has produced once it trained an epoch (a directory holding any of them, or an epoch-NNNN.pt, holds
#: a run); the other files of a run directory are written at its start and rewritten by the next
RESULT_FILES = ("last.pt", "best.pt", "log.jsonl")
RUN_FILES = RESULT_FILES + ("config.json", "config.toml", "run.json", "steps.csv", "epochs.csv", "learning_curve.png")


def claim_run_dir(out_dir: Path, overwrite: bool) -> None:
    """Refuse to start a fresh run in a directory that holds one (a checkpoint or an epoch log; naming them), or
    with ``overwrite`` remove every run file (checkpoints ``*.pt`` and ``tb/`` included) first. A directory left by
    a run that stopped before its first checkpoint holds only start-up files and is reused."""
    found = [name for name in RESULT_FILES if (out_dir / name).exists()]
    found += sorted(p.name for p in out_dir.glob("epoch-*.pt"))
    if found and not overwrite:
        raise FileExistsError(
            f"{out_dir} already holds a run ({', '.join(found)}): pass --resume to continue it, --overwrite to "
            f"replace it, or choose another --out"
        )
    if found:
        for path in [out_dir / n for n in RUN_FILES] + sorted(out_dir.glob("*.pt")):
            if path.exists():
                path.unlink()
        shutil.rmtree(out_dir / "tb", ignore_errors=True)
    else:  # start-up files of a run that never finished an epoch: its partial step log goes too
        for name in ("steps.csv", "epochs.csv"):
            if (out_dir / name).exists():
                (out_dir / name).unlink()


def write_text_atomic(path: Path, text: str) -> Path:
    """``path`` holding ``text``, replaced whole (:func:`hypliloc.atomic.write_text`: a failed write leaves the old
    file and no temporary, and is a :class:`hypliloc.runlock.WriteError` naming ``path``)."""
    with writing(path):
        return atomic.write_text(path, text)


def append_line(path: Path, line: str) -> None:
    """``line`` and a newline appended to ``path`` (a failure names it)."""
    with writing(path), open(path, "a") as f:
        f.write(line + "\n")


def drop_torn_tail(path: Path) -> None:
    """Remove a last line that has no newline (what a failed append leaves) from ``path``, when it exists."""
    if not path.is_file():
        return
    text = path.read_text()
    if text and not text.endswith("\n"):
        write_text_atomic(path, text[: text.rfind("\n") + 1])


def last_value(csv_path: Path, column: str) -> float:
    """The ``column`` value of ``csv_path``'s last row that has one (0 for a missing or empty file)."""
    import csv

    if not csv_path.is_file():
        return 0
    with open(csv_path, newline="") as f:
        values = [r[column] for r in csv.DictReader(f) if r.get(column) not in (None, "")]
    return float(values[-1]) if values else 0


def truncate_log(log_path: Path, epochs_done: int) -> list[dict]:
    """Keep only the log lines of epochs ``<= epochs_done`` (a fresh run: none), and return their records; a torn
    line (a failed append: not JSON) is dropped. The file is rewritten only when that changes it."""
    if not log_path.exists():
        return []
    keep, records = [], []
    for line in log_path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if record["epoch"] <= epochs_done:
            keep.append(line)
            records.append(record)
    text = "".join(k + "\n" for k in keep)
    if text != log_path.read_text():
        write_text_atomic(log_path, text)
    return records


def epoch_copy(out_dir: Path, epoch: int) -> Path:
    """The kept copy of the checkpoint of epoch ``epoch``: ``out_dir/epoch-NNNN.pt``."""
    return out_dir / f"epoch-{epoch:04d}.pt"


def keep_epoch_copies(out_dir: Path, last_path: Path, epoch: int, keep_last: int) -> None:
    """With ``keep_last > 0``: ``epoch-NNNN.pt`` for this epoch (a hard link to ``last.pt`` where the file system
    allows, the directory then fsync'ed, else a copy written by :func:`hypliloc.atomic.write`), and only the
    ``keep_last`` latest such files kept (older ones are removed only after the new one is there)."""
    if keep_last <= 0:
        return
    target = epoch_copy(out_dir, epoch)
    with writing(target):
        if target.exists():
            target.unlink()
        try:
            os.link(last_path, target)
        except OSError:
            with open(last_path, "rb") as source:
                atomic.write(target, lambda f: shutil.copyfileobj(source, f), binary=True)
        else:
            atomic.sync_directory(out_dir)  # the new entry on disk, as atomic.write's rename
    for old in sorted(out_dir.glob("epoch-*.pt"))[:-keep_last]:
        old.unlink()


def write_provenance(out_dir: Path, config: TrainConfig, command, device, cache, batch_size: int, world: int,
                     resumed: dict | None, precision: dict | None = None) -> None:
    """run.json (see :mod:`hypliloc.provenance`) with the TrainConfig, the model's resolved ModelConfig (when the
    preset is a known one), how the batch was split and ``precision`` (:func:`hypliloc.provenance.record_precision`).

    It is built in the directory ``.run.json.tmp`` (a fixed name: one writer per run directory, so one that a
    killed run left is the next run's to replace) and, when complete, written over run.json by
    :func:`hypliloc.atomic.write`. A resume appends its
    entry to the existing run.json; one that cannot be read (torn by a failed write) is replaced by this run's
    record, with a note on stderr."""
    from hypliloc.provenance import record_precision, run_record, write_run_json

    configs = {"train": config.to_dict(), "batch": {"global": batch_size, "processes": world}}
    try:
        from hypliloc.model import get_config

        configs["model"] = json.loads(json.dumps(dataclasses.asdict(get_config(config.model,
                                                                               **config.model_overrides))))
    except ValueError:  # a model given by the caller under a name the presets do not know (test fakes)
        configs["model"] = None
    target = out_dir / "run.json"
    with writing(target):
        stage = out_dir / ".run.json.tmp"
        shutil.rmtree(stage, ignore_errors=True)
        stage.mkdir()
        try:
            if resumed is not None and target.is_file():
                try:
                    json.loads(target.read_text())
                    shutil.copyfile(target, stage / "run.json")
                except ValueError:
                    print(f"note: {target} cannot be read (a write that failed?): it is written anew, without "
                          f"the earlier runs' entries", file=sys.stderr, flush=True)
            write_run_json(stage, run_record(command, device, cache, configs), resumed=resumed)
            if precision is not None:
                record_precision(stage, precision)
            with open(stage / "run.json", "rb") as staged:
                atomic.write(target, lambda f: shutil.copyfileobj(staged, f), binary=True)
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def write_resolved_config(out_dir: Path, config: TrainConfig, data) -> Path:
    """``OUT/config.toml``: every TrainConfig field as resolved (preset and flags applied) and the cache, as a
    ``--config`` file that gives this run again (``hypliloc train --config OUT/config.toml --out NEW``); replaced
    whole (:func:`hypliloc.tomlwriter.write`)."""
    from hypliloc import tomlwriter

    body = {"data": None if data is None else str(data), **config.to_dict()}
    path = out_dir / "config.toml"
    with writing(path):
        return tomlwriter.write(path, {"train": body})


def write_learning_curve(log_path: Path, png: Path) -> None:
    """``learning_curve.png`` from the run's ``log.jsonl``, written atomically (:func:`hypliloc.atomic.write_named`
    through the fixed temporary ``.learning_curve.tmp.png``: a failed write leaves the previous figure and no
    temporary, and one that a killed run left is replaced by the next figure: one writer per run directory)."""
    from hypliloc.plots import learning_curve_figure

    records = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    title = f"{png.parent.name}: validation error per epoch"
    with writing(png):
        atomic.write_named(png, lambda tmp: learning_curve_figure(records, tmp, title=title),
                           temp=f".{png.stem}.tmp.png")


def epoch_summary(record: dict, epochs: int, eta_s: float) -> str:
    """The one line printed after every epoch (with or without progress bars)."""
    val = record.get("val")
    val_txt = f", val t {val['t_mean']:.2f} m / r {val['r_mean']:.2f} deg" if val else ""
    return (f"epoch {record['epoch']}/{epochs}: loss {record['train'].get('loss', float('nan')):.4f}, "
            f"{record['samples_per_s']:.1f} samples/s{val_txt}, ETA {eta_s / 60:.1f} min")


def resume_hint(command: list[str] | None, last_path: Path, epoch: int, batches: int, step: int) -> str:
    """The line printed after Ctrl-C: where the run stopped and the command that continues it."""
    argv = list(provenance.typed_command() if command is None else command)
    if "--resume" not in argv:
        argv.append("--resume")
    cmd = " ".join(shlex.quote(a) for a in argv)
    return (f"interrupted in epoch {epoch + 1} after {batches} batches (step {step}): wrote {last_path}; "
            f"resume with: {cmd}")
