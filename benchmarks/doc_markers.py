"""A script's report written into a docs file between a pair of markers, so that a table in the docs is the
script's own output: ``<!-- NAME:begin -->``, a newline, the report, ``<!-- NAME:end -->`` (``geometry.py --docs``
with one pair per thread count, ``mixed_precision.py --docs``, and HypLiLoc's studies ``ablation --docs`` and
``ablation_significance --write``).

A public tool of the repository (``benchmarks/__init__.py`` says why it lives here): :func:`write_between_markers`
is what the benchmarks and the studies import, and the module imports only the standard library."""

from __future__ import annotations

from pathlib import Path


def write_between_markers(path: Path, name: str, report: str) -> None:
    """Replace what stands between ``<!-- {name}:begin -->`` and ``<!-- {name}:end -->`` in ``path`` with a newline
    and ``report`` (as it is: end it with a newline to keep the end marker on a line of its own).

    Raises:
        ValueError: ``path`` does not hold exactly one such pair with the begin marker first (naming the file and
            the markers).
    """
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = path.read_text()
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{path}: needs exactly one {begin} ... {end} pair")
    head, rest = text.split(begin)
    path.write_text(head + begin + "\n" + report + rest[rest.index(end):])
