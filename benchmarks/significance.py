"""Welch's t-test for the comparisons docs/results.md draws between rows of its ablation tables.

Each table row of docs/results.md gives ``mean ± std`` (sample standard deviation) over ``n`` seeds for the test
translation error; Welch's test needs nothing else: ``t = (m1 - m2) / sqrt(s1^2/n1 + s2^2/n2)`` with the
Welch-Satterthwaite degrees of freedom ``nu = (s1^2/n1 + s2^2/n2)^2 / ((s1^2/n1)^2/(n1-1) + (s2^2/n2)^2/(n2-1))``
and the two-sided p-value ``P(|T_nu| >= |t|) = I_{nu/(nu+t^2)}(nu/2, 1/2)`` (regularised incomplete beta, from
mpmath). With 3 seeds a row's spread is itself uncertain, so p-values near 0.05 are weak evidence either way.

``python benchmarks/significance.py [--doc docs/results.md] [--write]`` prints one line per comparison (the pairs
below, named by their variants) as a markdown table; ``--write`` also puts it into the page between its
``significance`` markers (``benchmarks/doc_markers.py``), so the table follows the ablation tables that
``examples/hypliloc/studies/ablation.py --docs`` writes from their records.

``python benchmarks/significance.py --runs RESULTS_JSON --by KEY --metric NAME [NAME ...]`` tests per-seed values
instead: ``RESULTS_JSON`` holds one record per run (a list, or an object whose ``"runs"`` is that list), the runs are
grouped by their ``KEY`` (in order of first appearance), and each metric of the first group is tested against every
other group's, each group summarised as ``mean ± std (ddof 1), n``. The Poincare VAE's comparison
(examples/poincare_vae/README.md): ``--runs examples/poincare_vae/results/results.json --by latent --metric elbo
log_likelihood``.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
from pathlib import Path

import mpmath

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module doc_markers
from doc_markers import write_between_markers  # noqa: E402  (the table written into the page)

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


def welch(a: tuple[float, float, int], b: tuple[float, float, int]) -> tuple[float, float, float]:
    """``(t, nu, p)`` of Welch's two-sided test for two ``(mean, std, n)`` summaries."""
    (m1, s1, n1), (m2, s2, n2) = a, b
    v1, v2 = s1 * s1 / n1, s2 * s2 / n2
    t = (m1 - m2) / math.sqrt(v1 + v2)
    nu = (v1 + v2) ** 2 / (v1 * v1 / (n1 - 1) + v2 * v2 / (n2 - 1))
    p = float(mpmath.betainc(nu / 2, 0.5, 0, nu / (nu + t * t), regularized=True))
    return t, nu, p


def summarise(values: list[float]) -> tuple[float, float, int]:
    """``(mean, std, n)`` of per-seed values, the std with ddof 1 (what :func:`welch` takes)."""
    if len(values) < 2:
        raise ValueError(f"Welch's test needs at least 2 values per group, got {len(values)}")
    return statistics.mean(values), statistics.stdev(values), len(values)


def read_runs(path: Path, by: str, metric: str) -> dict[str, list[float]]:
    """``{group: [metric of each run]}`` of a results.json of per-run records, grouped by ``by``, in file order."""
    data = json.loads(Path(path).read_text())
    runs = data["runs"] if isinstance(data, dict) else data
    groups: dict[str, list[float]] = {}
    for run in runs:
        groups.setdefault(str(run[by]), []).append(float(run[metric]))
    return groups


def run_tests(path: Path, by: str, metrics: list[str]) -> list[tuple[str, str, str, tuple, tuple, float, float, float]]:
    """``(metric, first group, other group, its summary, the other's, t, df, p)`` for each metric and each group
    after the first of :func:`read_runs`, Welch's two-sided test of the first group against it."""
    out = []
    for metric in metrics:
        groups = read_runs(path, by, metric)
        (first, values), *others = groups.items()
        for name, other in others:
            a, b = summarise(values), summarise(other)
            out.append((metric, first, name, a, b, *welch(a, b)))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--doc", default="docs/results.md", help="the page whose tables are read")
    parser.add_argument("--runs", help="a results.json of per-run records: test per-seed values instead of --doc")
    parser.add_argument("--by", help="with --runs: the record key that names a run's group")
    parser.add_argument("--metric", nargs="+", help="with --runs: the record keys to test")
    parser.add_argument("--write", action="store_true",
                        help=f"also write the table into --doc between its <!-- {MARKER}:begin/end --> markers "
                             "(a sentence saying there is nothing to test while its tables hold no number)")
    args = parser.parse_args(argv)
    if args.write and args.runs:
        parser.error("--write writes the --doc comparisons; it does not go with --runs")
    if args.runs:
        if not args.by or not args.metric:
            parser.error("--runs needs --by and --metric")
        print("| metric | first group | other group | t | df | two-sided p |")
        print("|---|---|---|---:|---:|---:|")
        for metric, first, name, a, b, t, nu, p in run_tests(Path(args.runs), args.by, args.metric):
            print(f"| {metric} | {first}: {a[0]:.2f} ± {a[1]:.2f} ({a[2]}) "
                  f"| {name}: {b[0]:.2f} ± {b[1]:.2f} ({b[2]}) | {t:.2f} | {nu:.1f} | {p:.3f} |")
        return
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
    row missing reads ``not in DOC``."""
    lines = ["| comparison | t mean (m) | t | df | two-sided p |", "|---|---|---:|---:|---:|"]
    for first, second, label in PAIRS:
        if first not in rows or second not in rows:
            lines.append(f"| {label} | not in {doc} | | | |")
            continue
        a, b = rows[first], rows[second]
        t, nu, p = welch(a, b)
        lines.append(f"| {label} | {a[0]:.1f} ± {a[1]:.1f} -> {b[0]:.1f} ± {b[1]:.1f} | {t:.2f} | {nu:.1f} | {p:.3f} |")
    return lines


if __name__ == "__main__":
    main()
