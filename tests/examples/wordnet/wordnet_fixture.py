"""A small WordNet 3.0 database (the ``wndb(5WN)`` file format) for the examples/wordnet tests.

``write_database(root, synsets)`` writes ``data.*``, ``index.*`` and ``*.exc`` for noun synsets given as
``(name, lexfile, hypernyms, instance_hypernyms)``: ``name`` is ``lemma.n.NN`` (the sense number is the synset's
place in the lemma's ``index.noun`` entry, so it must count up from 01 per lemma in the order given), pointers are
names. Every pointer is written in both directions, as WordNet does (``@``/``~`` hypernym/hyponym, ``@i``/``~i``
instance hypernym/hyponym), and each ``data.noun`` line starts with its own byte offset.
"""

from collections import defaultdict
from pathlib import Path

HEADER = (
    "  1 Test fixture in the WordNet database format, written by tests/examples/wordnet/wordnet_fixture.py.  \n"
    "  2 WordNet {version} Copyright 2006 by Princeton University.  All rights reserved.  \n"
)

#: The fixture hierarchy: a mammal subtree under a short chain to entity.n.01, with a second parent outside the
#: mammals (dog.n.01 -> domestic_animal.n.01), an instance (lassie.n.01), a lemma with two senses (dog.n.01,
#: dog.n.02), and the two hyponyms the released mammal filter drops (tusker.n.01, female_mammal.n.01).
SYNSETS = [
    ("entity.n.01", 3, [], []),
    ("organism.n.01", 3, ["entity.n.01"], []),
    ("animal.n.01", 5, ["organism.n.01"], []),
    ("person.n.01", 18, ["organism.n.01"], []),
    ("domestic_animal.n.01", 5, ["animal.n.01"], []),
    ("bird.n.01", 5, ["animal.n.01"], []),
    ("mammal.n.01", 5, ["animal.n.01"], []),
    ("female_mammal.n.01", 5, ["mammal.n.01"], []),
    ("placental.n.01", 5, ["mammal.n.01"], []),
    ("carnivore.n.01", 5, ["placental.n.01"], []),
    ("dog.n.01", 5, ["carnivore.n.01", "domestic_animal.n.01"], []),
    ("dog.n.02", 18, ["person.n.01"], []),
    ("cat.n.01", 5, ["carnivore.n.01"], []),
    ("elephant.n.01", 5, ["placental.n.01"], []),
    ("tusker.n.01", 5, ["elephant.n.01"], []),
    ("marsupial.n.01", 5, ["mammal.n.01"], []),
    ("kangaroo.n.01", 5, ["marsupial.n.01"], []),
    ("lassie.n.01", 18, [], ["dog.n.01"]),
]


def _data_lines(synsets, header: str) -> tuple[list[str], dict[str, int]]:
    out_ptrs = defaultdict(list)
    for name, _, hypers, insts in synsets:
        for h in hypers:
            out_ptrs[name].append(("@", h))
            out_ptrs[h].append(("~", name))
        for h in insts:
            out_ptrs[name].append(("@i", h))
            out_ptrs[h].append(("~i", name))

    def line(name, lexfile, offsets):
        lemma = name.split(".")[0]
        ptrs = "".join(f" {sym} {offsets[t]:08d} n 0000" for sym, t in out_ptrs[name])
        return f"{offsets[name]:08d} {lexfile:02d} n 01 {lemma} 0 {len(out_ptrs[name]):03d}{ptrs} | fixture gloss  \n"

    zero = defaultdict(int)
    offsets, pos = {}, len(header.encode())
    for name, lexfile, _, _ in synsets:  # widths do not depend on the offsets' values
        offsets[name] = pos
        pos += len(line(name, lexfile, zero).encode())
    return [line(name, lexfile, offsets) for name, lexfile, _, _ in synsets], offsets


def write_database(root: Path, synsets=SYNSETS, version: str = "3.0") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    header = HEADER.format(version=version)
    lines, offsets = _data_lines(synsets, header)
    (root / "data.noun").write_text(header + "".join(lines))
    senses = defaultdict(list)
    for name, _, _, _ in synsets:
        lemma, _, sense = name.split(".")
        senses[lemma].append((int(sense), offsets[name]))
    index = []
    for lemma in sorted(senses):
        offs = [o for s, o in sorted(senses[lemma])]
        if [s for s, _ in sorted(senses[lemma])] != list(range(1, len(offs) + 1)):
            raise ValueError(f"senses of {lemma!r} must be numbered 01, 02, ... in order")
        index.append(f"{lemma} n {len(offs)} 1 @ {len(offs)} 0 {' '.join(f'{o:08d}' for o in offs)}  \n")
    (root / "index.noun").write_text(header + "".join(index))
    for pos in ("verb", "adj", "adv"):
        (root / f"data.{pos}").write_text(header)
        (root / f"index.{pos}").write_text(header)
    for pos in ("noun", "verb", "adj", "adv"):
        (root / f"{pos}.exc").write_text("")
    return root


def brute_force_closure(synsets=SYNSETS) -> set[tuple[str, str]]:
    """Pairs (u, v): v reachable from u through hypernym and instance-hypernym pointers (WordNet's instances are
    leaves with instance pointers only, where this is the released scripts' rule)."""
    up = {name: hypers + insts for name, _, hypers, insts in synsets}
    pairs = set()
    for name in up:
        stack, seen = list(up[name]), set()
        while stack:
            h = stack.pop()
            if h not in seen:
                seen.add(h)
                stack.extend(up[h])
        pairs.update((name, h) for h in seen)
    return pairs
