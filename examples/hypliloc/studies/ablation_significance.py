"""Welch's t-test for the comparisons docs/results.md draws between rows of its ablation tables.

Each table row of docs/results.md gives ``mean ± std`` (sample standard deviation) over ``n`` seeds for the test
translation error; Welch's test (``benchmarks.significance.welch``, its formula there) needs nothing else.

``python -m examples.hypliloc.studies.ablation_significance [--doc docs/results.md] [--write]`` prints one line per
comparison (the pairs below, named by their variants) as a markdown table; ``--write`` also puts it into the page
between its ``significance`` markers (``benchmarks.doc_markers``), so the table follows the ablation tables that
``python -m examples.hypliloc.studies.ablation --docs`` writes from their records.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

# Welch's test and the marker writer: public tools of the repository (benchmarks/__init__.py), importable from the
# repository root, where this study runs
from benchmarks.doc_markers import write_between_markers
from benchmarks.significance import welch

#: the marker pair of the page's table (``<!-- significance:begin -->`` ... ``<!-- significance:end -->``)
MARKER = "significance"
#: what stands between the markers while the page's tables hold no number
NO_ROWS = "The tables hold no recorded number yet, so there is nothing to test here."

#: (first variant, second variant, what the comparison is in the docs)
PAIRS = [
    ("base", "+sph", "base -> + spherical branch"),
    ("+sph", "+fusion", "+ spherical branch -> + fusion block"),
    ("base", "+fusion", "base -> + fusion block"),
    ("+fusion", "+metric", "w/o M -> + learnable metric"),
    ("base", "+ga", "base -> + graph attention"),
    ("+metric", "no_hyperbolic", "full -> w/o hyperbolic"),
    ("+metric", "no_euclidean", "full -> w/o Euclidean"),
    ("metric_free", "metric_symmetric", "no constraint -> symmetric"),
    ("sph", "3d+sph", "Sph. -> 3D + Sph."),
    ("bev", "3d+bev", "BEV -> 3D + BEV"),
    ("sph", "sph+bev", "Sph. -> Sph. + BEV"),
    ("sph+bev", "3d+sph+bev", "Sph. + BEV -> 3D + Sph. + BEV"),
]

_ROW = re.compile(r"^\| [^|]+ \| `(?P<variant>[^`]+)`[^|]*\|[^|]*\| (?P<mean>[\d.]+) ± (?P<std>[\d.]+) \|.*\| (?P<n>\d+)/\d+ \|")


def read_rows(doc: Path) -> dict[str, tuple[float, float, int]]:
    """``{variant: (mean, std, n)}`` of the t mean column of every ablation table row in ``doc``."""
    rows = {}
    for line in doc.read_text().splitlines():
        m = _ROW.match(line)
        if m:
            rows.setdefault(m["variant"], (float(m["mean"]), float(m["std"]), int(m["n"])))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--doc", default="docs/results.md", help="the page whose tables are read")
    parser.add_argument("--write", action="store_true",
                        help=f"also write the table into --doc between its <!-- {MARKER}:begin/end --> markers "
                             "(a sentence saying there is nothing to test while its tables hold no number)")
    args = parser.parse_args(argv)
    rows = read_rows(Path(args.doc))
    table = doc_table(rows, args.doc)
    print("\n".join(table))
    if args.write:
        try:
            write_between_markers(Path(args.doc), MARKER, ("\n".join(table) if rows else NO_ROWS) + "\n")
        except ValueError as e:  # the page lacks the marker pair
            parser.error(str(e))


def doc_table(rows: dict, doc: str) -> list[str]:
    """The markdown lines of the comparisons of :data:`PAIRS` between ``rows`` (:func:`read_rows`); a pair with a
    row that has no ``mean ± std`` (fewer than two recorded seeds, or no row of that name) says so. ``doc`` is not
    part of the text, so the table does not depend on how the page's path was given."""
    lines = ["| comparison | t mean (m) | t | df | two-sided p |", "|---|---|---:|---:|---:|"]
    for first, second, label in PAIRS:
        if first not in rows or second not in rows:
            lines.append(f"| {label} | a row with fewer than 2 recorded seeds | | | |")
            continue
        a, b = rows[first], rows[second]
        t, nu, p = welch(a, b)
        lines.append(f"| {label} | {a[0]:.1f} ± {a[1]:.1f} -> {b[0]:.1f} ± {b[1]:.1f} | {t:.2f} | {nu:.1f} | {p:.3f} |")
    return lines


if __name__ == "__main__":
    main()
