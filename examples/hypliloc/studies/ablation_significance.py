"""Welch's t-test for the comparisons docs/results.md draws between rows of its ablation tables.

Each table row of docs/results.md gives ``mean ± std`` (sample standard deviation) over ``n`` seeds for the test
translation error; Welch's test (``benchmarks.significance.welch``, its formula there) needs nothing else.

``python -m examples.hypliloc.studies.ablation_significance [--doc docs/results.md] [--write]`` prints one line per
comparison (the pairs below, named by their variants) as a markdown table; ``--write`` also puts it into the page
between its ``significance`` markers (``benchmarks.doc_markers``), so the table follows the ablation tables that
``python -m examples.hypliloc.studies.ablation --docs`` writes from their records.

Each line also says whether the difference is larger than the seed noise (two-sided p below :data:`ALPHA`) and, if
so, whether it goes the way the paper's Full-8 column goes. Under the table, a summary names the comparisons that
pass, alone and after Holm's step-down correction over all the tested pairs (Holm, "A simple sequentially
rejective multiple test procedure", Scand. J. Statistics 6, 1979: the k-th smallest of m p-values is compared with
``ALPHA / (m - k + 1)``, stopping at the first that fails), since a dozen tests at one level pass about
``ALPHA`` of a dozen by chance when no row differs.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

# Welch's test and the marker writer: public tools of the repository (benchmarks/__init__.py), importable from the
# repository root, where this study runs
from benchmarks.doc_markers import write_between_markers
from benchmarks.significance import welch

#: the level of every test (two-sided), and of the family under Holm's correction
ALPHA = 0.05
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

_ROW = re.compile(r"^\| [^|]+ \| `(?P<variant>[^`]+)`[^|]*\| (?P<paper>[\d.]+) / [\d.]+ \| (?P<mean>[\d.]+) ± "
                  r"(?P<std>[\d.]+) \|.*\| (?P<n>\d+)/\d+ \|")


def read_rows(doc: Path) -> dict[str, tuple[float, float, int]]:
    """``{variant: (mean, std, n)}`` of the t mean column of every ablation table row in ``doc``."""
    return {variant: row[1:] for variant, row in _read(doc).items()}


def read_paper(doc: Path) -> dict[str, float]:
    """``{variant: the paper's Full-8 mean translation error}`` of the same rows (:func:`read_rows`)."""
    return {variant: row[0] for variant, row in _read(doc).items()}


def _read(doc: Path) -> dict[str, tuple[float, float, float, int]]:
    rows = {}
    for line in doc.read_text().splitlines():
        m = _ROW.match(line)
        if m:
            rows.setdefault(m["variant"], (float(m["paper"]), float(m["mean"]), float(m["std"]), int(m["n"])))
    return rows


def holm(pvalues: dict[str, float], alpha: float = ALPHA) -> set[str]:
    """The keys of ``pvalues`` whose hypotheses Holm's step-down procedure rejects at family level ``alpha``."""
    rejected = set()
    ordered = sorted(pvalues.items(), key=lambda kv: kv[1])
    for k, (key, p) in enumerate(ordered):
        if p >= alpha / (len(ordered) - k):
            break
        rejected.add(key)
    return rejected


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--doc", default="docs/results.md", help="the page whose tables are read")
    parser.add_argument("--write", action="store_true",
                        help=f"also write the table into --doc between its <!-- {MARKER}:begin/end --> markers "
                             "(a sentence saying there is nothing to test while its tables hold no number)")
    args = parser.parse_args(argv)
    rows = read_rows(Path(args.doc))
    table = doc_table(rows, args.doc, read_paper(Path(args.doc)))
    print("\n".join(table))
    if args.write:
        try:
            write_between_markers(Path(args.doc), MARKER, ("\n".join(table) if rows else NO_ROWS) + "\n")
        except ValueError as e:  # the page lacks the marker pair
            parser.error(str(e))


def doc_table(rows: dict, doc: str, paper: dict[str, float] | None = None) -> list[str]:
    """The markdown lines of the comparisons of :data:`PAIRS` between ``rows`` (:func:`read_rows`), then the
    summary; a pair with a row that has no ``mean ± std`` (fewer than two recorded seeds, or no row of that name)
    says so. ``paper`` (:func:`read_paper`) gives the direction each comparison takes in the paper. ``doc`` is not
    part of the text, so the table does not depend on how the page's path was given."""
    paper = paper or {}
    lines = ["| comparison | t mean (m) | t | df | two-sided p | paper t mean (m) | larger than the noise? |",
             "|---|---|---:|---:|---:|---|---|"]
    tested: dict[str, float] = {}
    for first, second, label in PAIRS:
        if first not in rows or second not in rows:
            lines.append(f"| {label} | a row with fewer than 2 recorded seeds | | | | | |")
            continue
        a, b = rows[first], rows[second]
        t, nu, p = welch(a, b)
        tested[label] = p
        ours = f"{a[0]:.1f} ± {a[1]:.1f} -> {b[0]:.1f} ± {b[1]:.1f}"
        if first in paper and second in paper:
            theirs = f"{paper[first]:.2f} -> {paper[second]:.2f}"
            same_way = (b[0] - a[0]) * (paper[second] - paper[first]) > 0
            way = "as in the paper" if same_way else "the other way from the paper"
        else:
            theirs, way = "", "the paper has no such pair"
        verdict = f"yes, {way}" if p < ALPHA else "no"
        lines.append(f"| {label} | {ours} | {t:.2f} | {nu:.1f} | {p:.3f} | {theirs} | {verdict} |")
    if tested:
        alone = [label for label, p in tested.items() if p < ALPHA]
        family = holm(tested)
        lines += ["", f"Larger than the noise at p < {ALPHA} (Welch, two-sided, each alone): "
                  f"{_names(alone)}. After Holm's correction over the {len(tested)} tested comparisons: "
                  f"{_names([label for label in tested if label in family])}."]
    return lines


def _names(labels: list[str]) -> str:
    return "; ".join(labels) if labels else "none"


if __name__ == "__main__":
    main()
