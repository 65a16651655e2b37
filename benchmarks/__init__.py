"""hypgeo's benchmarks: accuracy, range and speed of the library's ops and layers against geoopt and mpmath.

Each module is a script run from the repository root as ``python -m benchmarks.NAME`` (``--help`` lists its
options); it imports hypgeo as an installed package, through its public API (no ``hypgeo._*`` module and no
name starting with ``_``: tests/benchmarks/test_public_imports.py parses every script and lists the one
exception, ``row_blocks``' block size, whose public re-export is pending), and its sibling helpers as
``benchmarks.timing_cli`` (a timing benchmark's options, checks, report head and output). Beside them the device check (``device_check.sh`` /
``device_check.py``: what only a CUDA machine shows, of both packages). HypLiLoc's studies live with the
application, in ``examples/hypliloc/studies/``.

Two modules here are public tools of the whole repository, not benchmarks' internals: ``benchmarks.doc_markers``
(``write_between_markers``: a report written between its markers in a docs file) and ``benchmarks.significance``
(``welch``, ``summarise``, ``run_tests``: Welch's test of per-seed groups, also a ``python -m`` command). Their
functions are the interface the other houses import: hypgeo's benchmarks and examples (``examples/poincare_vae``,
``examples/tree_transformer``, ``examples/wordnet``) and HypLiLoc's studies (``from benchmarks.significance import
welch``, from the repository root where a study runs). They stay in ``benchmarks/`` rather than in hypgeo (a
geometry library, which has no business with t-tests or markdown files) or in a third top-level package (a house
for two small modules, and the path ``benchmarks/significance.py`` is the one the READMEs, docs/results.md and the
committed result tables cite), and they import only the standard library and mpmath, never a benchmark, hypgeo or
hypliloc, so a house that imports them depends on nothing else of this one.
"""
