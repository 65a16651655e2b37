"""Scalar logs a person can plot: ``steps.csv`` and ``epochs.csv`` always, TensorBoard event files when installed.

``steps.csv``: one row per optimiser step: ``step, epoch, batch, loss, <loss terms>, lr, samples_per_s`` (the
throughput of that step, wall clock). ``epochs.csv``: one row per epoch, the log.jsonl record flattened to scalars
with ``/`` joining the keys (``train/loss``, ``val/t_mean``, ``val/heads/sph/t_median``, ...). A row with a key the
file has no column for (the first validated epoch after unvalidated ones) rewrites the file with the wider header;
cells a row lacks are empty. A rewrite (that one, and a resume's truncation) replaces the file whole
(:func:`hypliloc.atomic.write`, through the temporary ``.NAME.tmp`` beside it), so a kill or a full disk on the way
leaves the rows as they were.

TensorBoard: with the ``tensorboard`` package importable, the same scalars go to ``tb/`` under the run directory
(``torch.utils.tensorboard.SummaryWriter``); without it nothing else happens. A resumed run first drops the rows
after the step / epoch it continues from, so the files read as one uninterrupted run.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from hypliloc import atomic


def flatten(record: dict, prefix: str = "") -> dict[str, float]:
    """Nested dict -> ``{"a/b": number}`` of its int / float / bool leaves (strings and lists dropped)."""
    out: dict[str, float] = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "/"))
        elif isinstance(value, (int, float)) and value is not None:
            out[name] = float(value)
    return out


class _Csv:
    """A CSV file whose header is the union of its rows' keys in first-seen order."""

    def __init__(self, path: Path):
        self.path = path
        self.columns: list[str] | None = None
        if path.is_file():
            with open(path, newline="") as f:
                self.columns = next(csv.reader(f), None)

    def truncate(self, key: str, last: float) -> None:
        """Keep the rows whose ``key`` column is ``<= last`` (all rows dropped when ``last`` is 0)."""
        if not self.path.is_file() or self.columns is None:
            return
        with open(self.path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get(key) not in (None, "") and float(r[key]) <= last]
        self._rewrite(self.columns, rows)

    def _rewrite(self, columns: list[str], rows: list[dict]) -> None:
        """The file replaced whole by the header ``columns`` and ``rows`` (:func:`hypliloc.atomic.write`), through
        the temporary ``.NAME.tmp`` beside it (a fixed name: one writer per run directory,
        :func:`hypliloc.runlock.hold`, which removes one that a killed writer left). A failure leaves the file as
        it was and no temporary, and is an ``OSError`` naming the file."""
        def write(f) -> None:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows(rows)

        atomic.write(self.path, write, newline="", temp=f".{self.path.name}.tmp")

    def write(self, row: dict) -> None:
        added = [k for k in row if k not in (self.columns or [])]
        if added and self.columns is not None and self.path.is_file():  # widen the header: rewrite the file
            with open(self.path, newline="") as f:
                rows = list(csv.DictReader(f))
            self._rewrite(self.columns + added, rows)
            self.columns += added
        new = self.columns is None or not self.path.is_file()
        if self.columns is None:
            self.columns = list(row)
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns)
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(row.get(k)) for k in self.columns})


def _fmt(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return repr(float(value)) if isinstance(value, float) else str(value)


class ScalarLog:
    """``steps.csv`` + ``epochs.csv`` in ``out_dir`` (+ TensorBoard when installed). ``resume_step`` /
    ``resume_epoch`` (0 for a fresh run) say where a resumed run continues: rows after them are dropped."""

    def __init__(self, out_dir, resume_step: int = 0, resume_epoch: int = 0, tensorboard: bool = True):
        out_dir = Path(out_dir)
        self.steps, self.epochs = _Csv(out_dir / "steps.csv"), _Csv(out_dir / "epochs.csv")
        self.steps.truncate("step", resume_step)
        self.epochs.truncate("epoch", resume_epoch)
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # the tensorboard package is optional
                SummaryWriter = None
            if SummaryWriter is not None:
                self.writer = SummaryWriter(str(out_dir / "tb"), purge_step=resume_step or None)

    def step(self, row: dict) -> None:
        """One optimiser step's scalars (must hold ``step``)."""
        self.steps.write(row)
        if self.writer is not None:
            for k, v in row.items():
                if k not in ("step", "epoch", "batch") and v is not None:
                    self.writer.add_scalar(f"step/{k}", v, row["step"])

    def epoch(self, record: dict) -> None:
        """One epoch's log.jsonl record (must hold ``epoch`` and ``step``)."""
        flat = flatten(record)
        self.epochs.write(flat)
        if self.writer is not None:
            for k, v in flat.items():
                if k not in ("epoch", "step"):
                    self.writer.add_scalar(f"epoch/{k}", v, int(record["epoch"]))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
