"""HypLiLoc's studies: the scripts behind the application's numbers in the docs (trainings of many variants,
measurements of a cache, a checkpoint or an evaluation's predictions), each a module run from the repository root
as ``python -m examples.hypliloc.studies.NAME`` (``--help`` lists its options; the paths they take and write,
``data/sim``, ``docs/runs/...``, are the repository's). A study that trains a fixed set of runs reads its recipe
from a committed TOML file, ``recipes/NAME.toml`` (``recipe.py`` checks it). They import hypliloc as an installed
package, one another relatively (``from . import NAME``) and two helpers they share with hypgeo's side as
``benchmarks.doc_markers`` and ``benchmarks.significance``, never through ``sys.path``; hypgeo's own benchmarks are
in ``benchmarks/``.
"""
