"""Atomic file writes: the one rule by which hypliloc replaces a file.

The rule: the content goes to a temporary file in the target's directory (so the rename never crosses a file
system), which is flushed and fsync'ed, then ``os.replace``'d over the target (atomic on POSIX and Windows), and
then the directory is fsync'ed where the platform supports it (POSIX; a file system that refuses a directory fsync,
``EINVAL`` / ``ENOTSUP``, is taken as not supporting it), so that the rename is on disk too. A reader, and a crash
at any point, sees the old file or the new one, never part of one. A failure on the way (a full disk, an error of
the writer, Ctrl-C) removes the temporary, leaves the old file as it was and is re-raised; an ``OSError`` then names
the target (its ``filename``), not the temporary. The new file gets the permissions a plain ``open(path, "w")``
gives (``0o666`` less the umask).

One exception to the fsyncs, for a set of many files that can be made again and that a marker file declares
complete (a preprocessing cache's scans and its ``manifest.json``): each file of the set is written with
``durable=False`` (temporary, ``os.replace``, no fsync of the file or the directory: a reader still never sees half
a file), and :func:`sync_all` (one ``os.sync`` of every file system) runs before the marker is written by the full
rule, so a marker on disk means the set is on disk. An fsync costs about 7 ms on the machines these notes were
measured on, which over the 9045 scans of the demo's cache is about a minute of CPU-idle waiting.

Three forms: :func:`write` (a writer given the open temporary file), :func:`write_text`, and :func:`write_named`
(a writer given the temporary's name, for those that open the file themselves: ``np.savez``, a figure's
``savefig``, which picks its format from the name's ending).

Temporaries are dot files named for their target: ``.NAME.XXXXXXXX.tmp`` (unique, so concurrent writers of one
file never share one), ``.NAME.XXXXXXXX.tmp.EXT`` for :func:`write_named` with ``suffix=".EXT"``, or a fixed
``temp`` name chosen by a caller that is the only writer of its directory (``.steps.csv.tmp``: the next write of
the file reuses what a killed one left). :func:`temporaries` finds those a killed writer left, for whoever owns the
directory next to remove (:func:`hypliloc.runlock.hold`, :func:`hypliloc.data.preprocess.preprocess`).

This module imports nothing of hypliloc (the data package uses it too); :func:`hypliloc.runlock.writing` turns its
errors into one line naming the file.
"""

from __future__ import annotations

import errno
import os
import secrets
from pathlib import Path
from typing import IO, Callable

__all__ = ["write", "write_text", "write_named", "temporaries", "sync_directory", "sync_all"]

#: errnos of a directory fsync that the file system does not support (the rename stands; nothing more to do)
_NO_DIRECTORY_SYNC = {errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP}


def sync_directory(directory: str | os.PathLike) -> None:
    """fsync ``directory`` (the entries renamed into it reach the disk), where the platform supports it: not on
    Windows (no directory handles), nor on a file system that answers EINVAL / ENOTSUP; other errors raise."""
    if os.name == "nt":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as err:
        if err.errno not in _NO_DIRECTORY_SYNC:
            raise
    finally:
        os.close(fd)


def sync_all() -> None:
    """Write every file system's pending data to disk (``os.sync``; where the platform has none, as on Windows,
    nothing): what a set written with ``durable=False`` needs before its completion marker."""
    if hasattr(os, "sync"):
        os.sync()


def _create(path: Path, temp: str | None, suffix: str) -> tuple[int, Path]:
    """A new temporary for ``path`` in its directory, opened for writing: ``(fd, its path)``; the name ``temp``
    (replaced when it exists) or ``.NAME.XXXXXXXX.tmp<suffix>`` (created exclusively)."""
    if temp is not None:
        if os.path.basename(temp) != temp or not temp.startswith("."):
            raise ValueError(f"atomic write of {path}: temp {temp!r} must be a dot-file name, no directory")
        tmp = path.with_name(temp)
        return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666), tmp
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{suffix}")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path))


def _replace(path: Path, tmp: Path, durable: bool) -> Path:
    os.replace(tmp, path)
    if durable:
        sync_directory(path.parent)
    return path


def _failed(err: BaseException, path: Path, tmp: Path) -> None:
    """Remove the temporary; an OSError names the target."""
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
    if isinstance(err, OSError) and (err.filename is None or os.fspath(err.filename) == os.fspath(tmp)):
        err.filename = str(path)


def write(path: str | os.PathLike, writer: Callable[[IO], object], *, binary: bool = False,
          newline: str | None = None, temp: str | None = None, durable: bool = True) -> Path:
    """``path`` replaced whole by what ``writer(f)`` writes to ``f``, the temporary opened for writing (bytes with
    ``binary``, else text with ``newline`` as ``open`` takes it), by the rule above; ``temp``: a fixed temporary
    name (a dot file) for a directory with one writer; ``durable=False``: no fsync (a file of a set that
    :func:`sync_all` completes, see above). Returns ``path``.

    Raises:
        ValueError: ``temp`` is not a dot-file name.
        OSError: from the writer or the file system, naming ``path``; the old ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = _create(path, temp, "")
    try:
        with os.fdopen(fd, "wb" if binary else "w", newline=None if binary else newline) as f:
            writer(f)
            f.flush()
            if durable:
                os.fsync(f.fileno())
        return _replace(path, tmp, durable)
    except BaseException as err:
        _failed(err, path, tmp)
        raise


def write_text(path: str | os.PathLike, text: str, *, temp: str | None = None) -> Path:
    """``path`` replaced whole by ``text`` (:func:`write`)."""
    return write(path, lambda f: f.write(text), temp=temp)


def write_named(path: str | os.PathLike, writer: Callable[[Path], object], *, suffix: str = "",
                temp: str | None = None) -> Path:
    """``path`` replaced whole by the file ``writer(tmp)`` writes at the temporary's name ``tmp`` (which ends in
    ``suffix``, e.g. ``".png"`` for a writer that picks the format from it, ``".npz"`` for ``np.savez``), by the
    rule above; ``temp`` as for :func:`write`. Returns ``path``."""
    path = Path(path)
    fd, tmp = _create(path, temp, suffix)
    os.close(fd)
    try:
        writer(tmp)
        fd = os.open(tmp, os.O_RDWR)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        return _replace(path, tmp, True)
    except BaseException as err:
        _failed(err, path, tmp)
        raise


def temporaries(directory: str | os.PathLike) -> list[Path]:
    """The files of ``directory`` named as this module's temporaries (``.*.tmp``, ``.*.tmp.*``), sorted: what
    writers killed before their rename left (only for the directory's owner to remove: a live writer's is among
    them)."""
    directory = Path(directory)
    found = set(directory.glob(".*.tmp")) | set(directory.glob(".*.tmp.*"))
    return sorted(p for p in found if p.is_file() and not p.is_symlink())
