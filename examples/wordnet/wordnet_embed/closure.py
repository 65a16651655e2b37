"""Transitive closures of the WordNet noun hierarchy, as the paper's released data scripts build them.

The facebookresearch/poincare-embeddings repository (``wordnet/transitive_closure.py``) builds the noun closure
from nltk's WordNet as the set of pairs ``(u, v)``, ``v`` a hypernym of ``u`` at any distance:

- for every noun synset ``s``: ``(s, h)`` for every ``h`` in the closure of ``s`` under ``hypernyms()``;
- for every instance ``i`` of a noun synset: ``(i, h)`` for every ``h`` in the closure of ``i`` under
  ``instance_hypernyms()``, and ``(i, g)`` for every ``g`` in the closure of such an ``h`` under ``hypernyms()``.

The nodes are the synsets that occur in a pair. On WordNet 3.0 this gives 82,115 nouns and 743,086 pairs, the
figures of the paper (test ``test_real_wordnet_counts``, run where the database is installed).

The mammal subtree: the nodes with ``mammal.n.01`` among their hypernyms, with ``mammal.n.01`` itself, and the
pairs between them; the released script then drops pairs through a list of regular expressions
(``wordnet/mammals_filter.txt``). Under its start-anchored matching two of them can act, dropping the pairs whose
hyponym is ``tusker.n.01`` or ``female_mammal.n.01``. The other 22 (a whitespace, then a name) could only match
the hypernym of a pair, and none of those names is the hypernym of a mammal pair in WordNet 3.0, so they drop
nothing whichever way they are read. Result: 1,180 nodes and 6,540 pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from wordnet_embed.database import open_wordnet

__all__ = ["Hierarchy", "noun_closure", "subtree", "mammal_closure", "load_closure", "MAMMAL_ROOT",
           "MAMMAL_DROPPED_HYPONYMS"]

MAMMAL_ROOT = "mammal.n.01"
#: Hyponyms whose pairs the released mammal filter drops (its ``^tusker.n.01`` and ``^female_mammal.n.01``).
MAMMAL_DROPPED_HYPONYMS = ("tusker.n.01", "female_mammal.n.01")


@dataclass(frozen=True, eq=False)
class Hierarchy:
    """A transitively closed is-a relation over ``n`` named nodes.

    ``names: tuple[str, ...]`` (sorted), ``edges: (E, 2)`` int64 rows ``(hyponym, hypernym)``, sorted and unique,
    no self pairs.
    """

    name: str
    names: tuple[str, ...]
    edges: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        e = np.asarray(self.edges)
        n = len(self.names)
        if e.ndim != 2 or e.shape[1] != 2 or e.dtype.kind not in "iu":
            raise ValueError(f"hierarchy {self.name!r}: edges must be an (E, 2) integer array, got {e.shape} {e.dtype}")
        if e.size and (e.min() < 0 or e.max() >= n):
            raise ValueError(f"hierarchy {self.name!r}: edge ids must lie in [0, {n}), got [{e.min()}, {e.max()}]")
        if (e[:, 0] == e[:, 1]).any():
            raise ValueError(f"hierarchy {self.name!r}: a node cannot be its own hypernym")
        keys = e[:, 0].astype(np.int64) * n + e[:, 1]
        if (np.diff(keys) <= 0).any():
            raise ValueError(f"hierarchy {self.name!r}: edges must be sorted and unique")

    @classmethod
    def from_pairs(cls, name: str, pairs) -> "Hierarchy":
        """Build from ``(hyponym_name, hypernym_name)`` pairs (duplicates allowed)."""
        pairs = set(pairs)
        names = tuple(sorted({x for p in pairs for x in p}))
        index = {s: i for i, s in enumerate(names)}
        e = np.array(sorted((index[a], index[b]) for a, b in pairs), dtype=np.int64).reshape(-1, 2)
        return cls(name, names, e)

    @property
    def n(self) -> int:
        return len(self.names)

    @cached_property
    def index(self) -> dict[str, int]:
        return {s: i for i, s in enumerate(self.names)}

    @cached_property
    def keys(self) -> np.ndarray:
        """``(E,)`` sorted int64 ``hyponym * n + hypernym``: membership by binary search."""
        return self.edges[:, 0] * self.n + self.edges[:, 1]

    def pairs(self) -> set[tuple[str, str]]:
        return {(self.names[a], self.names[b]) for a, b in self.edges}


def noun_closure(reader) -> Hierarchy:
    """The closure of all WordNet nouns from an nltk WordNet reader (see the module docstring)."""
    pairs = set()
    for synset in reader.all_synsets(pos="n"):
        name = synset.name()
        pairs.update((name, h.name()) for h in synset.closure(lambda s: s.hypernyms()))
        for instance in synset.instance_hyponyms():
            iname = instance.name()
            for h in instance.closure(lambda s: s.instance_hypernyms()):
                pairs.add((iname, h.name()))
                pairs.update((iname, g.name()) for g in h.closure(lambda s: s.hypernyms()))
    return Hierarchy.from_pairs("nouns", pairs)


def subtree(closure: Hierarchy, root: str, name: str, drop_hyponyms: tuple[str, ...] = ()) -> Hierarchy:
    """The pairs of ``closure`` between ``root`` and the nodes below it, without those whose hyponym is in
    ``drop_hyponyms``; nodes are those left in a pair."""
    if root not in closure.index:
        raise ValueError(f"{root!r} is not a node of the {closure.name!r} closure")
    r = closure.index[root]
    below = np.zeros(closure.n, dtype=bool)
    below[closure.edges[closure.edges[:, 1] == r, 0]] = True
    below[r] = True
    keep = below[closure.edges[:, 0]] & below[closure.edges[:, 1]]
    dropped = np.isin(closure.edges[:, 0], [closure.index[s] for s in drop_hyponyms if s in closure.index])
    kept = closure.edges[keep & ~dropped]
    return Hierarchy.from_pairs(name, ((closure.names[a], closure.names[b]) for a, b in kept))


def mammal_closure(nouns: Hierarchy) -> Hierarchy:
    """The mammal subtree of the released scripts (1,180 nodes, 6,540 pairs on WordNet 3.0)."""
    return subtree(nouns, MAMMAL_ROOT, "mammals", MAMMAL_DROPPED_HYPONYMS)


def load_closure(data: str, wordnet_dir: Path) -> Hierarchy:
    """The ``"nouns"`` closure or its ``"mammals"`` subtree, read from the WordNet database in ``wordnet_dir``."""
    if data not in ("nouns", "mammals"):
        raise ValueError(f"unknown closure {data!r}; expected 'nouns' or 'mammals'")
    with open_wordnet(wordnet_dir) as reader:
        nouns = noun_closure(reader)
    return nouns if data == "nouns" else mammal_closure(nouns)
