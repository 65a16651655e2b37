"""HypLiLoc's studies: the scripts behind the application's numbers in the docs (trainings of many variants,
measurements of a cache, a checkpoint or an evaluation's predictions), each a module run from the repository root
as ``python -m examples.hypliloc.studies.NAME`` (``--help`` lists its options; the paths they take and write,
``data/sim``, ``docs/runs/...``, are the repository's). They import hypliloc as an installed package and one another
relatively (``from . import NAME``), never through ``sys.path``; hypgeo's own benchmarks are in ``benchmarks/``.
"""
