"""hypgeo's benchmarks: accuracy, range and speed of the library's ops and layers against geoopt and mpmath.

Each module is a script run from the repository root as ``python -m benchmarks.NAME`` (``--help`` lists its
options); it imports hypgeo as an installed package and its sibling helpers as ``benchmarks.timing_cli`` (a timing
benchmark's options, checks, report head and output) and ``benchmarks.doc_markers`` (a report written between its
markers in a docs file). Beside them: ``significance`` (Welch's test of per-seed groups, which hypgeo's examples and
HypLiLoc's studies use) and the device check (``device_check.sh`` / ``device_check.py``: what only a CUDA machine
shows, of both packages). HypLiLoc's studies live with the application, in ``examples/hypliloc/studies/``.
"""
