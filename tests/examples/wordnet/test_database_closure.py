"""examples/wordnet: opening a database with nltk's reader, the noun closure and the mammal subtree.

The fixture database (conftest.py) runs everywhere nltk is installed; the counts of the real WordNet 3.0 run where
Debian's wordnet-base is installed (skipped otherwise)."""

import gzip
import re
from pathlib import Path

import numpy as np
import pytest
from wordnet_fixture import SYNSETS, brute_force_closure, write_database

pytest.importorskip("nltk")

import nltk.data  # noqa: E402
from wordnet_embed.closure import Hierarchy, mammal_closure, noun_closure, subtree  # noqa: E402
from wordnet_embed.database import DATABASE_FILES, DEFAULT_DIR, LEXNAMES, WordNetMissing, open_wordnet  # noqa: E402

REAL = DEFAULT_DIR / "data.noun"
MAN_LEXNAMES = Path("/usr/share/man/man5/lexnames.5WN.gz")


def test_fixture_closure_is_every_hypernym_and_instance_hypernym_pair(wordnet_dir):
    with open_wordnet(wordnet_dir) as wn:
        nouns = noun_closure(wn)
    assert nouns.pairs() == brute_force_closure()
    assert set(nouns.names) == {name for name, *_ in SYNSETS}
    assert ("lassie.n.01", "dog.n.01") in nouns.pairs() and ("lassie.n.01", "entity.n.01") in nouns.pairs()
    assert ("dog.n.01", "domestic_animal.n.01") in nouns.pairs()


def test_fixture_data_lines_start_with_their_byte_offsets(wordnet_dir):
    raw = (wordnet_dir / "data.noun").read_bytes()
    pos = 0
    for line in raw.splitlines(keepends=True):
        if not line.startswith(b" "):
            assert int(line[:8]) == pos
        pos += len(line)


def test_sense_numbers_follow_the_index_order(wordnet_dir):
    with open_wordnet(wordnet_dir) as wn:
        assert [s.name() for s in wn.synsets("dog")] == ["dog.n.01", "dog.n.02"]
        assert [h.name() for h in wn.synset("dog.n.02").hypernyms()] == ["person.n.01"]
        assert wn.synset("dog.n.01").lexname() == "noun.animal"


def test_mammal_subtree_keeps_pairs_below_mammal_and_drops_the_released_filter_hyponyms(wordnet_dir):
    with open_wordnet(wordnet_dir) as wn:
        mammals = mammal_closure(noun_closure(wn))
    below = {u for u, v in brute_force_closure() if v == "mammal.n.01"} | {"mammal.n.01"}
    expected = {(u, v) for u, v in brute_force_closure() if u in below and v in below}
    expected = {(u, v) for u, v in expected if u not in ("tusker.n.01", "female_mammal.n.01")}
    assert mammals.pairs() == expected
    assert "tusker.n.01" not in mammals.names and "female_mammal.n.01" not in mammals.names
    assert ("dog.n.01", "domestic_animal.n.01") not in mammals.pairs()  # the second parent is outside


def test_reader_leaves_nltk_data_path_as_it_was(wordnet_dir):
    before = list(nltk.data.path)
    with open_wordnet(wordnet_dir):
        assert len(nltk.data.path) == len(before) + 1
    assert nltk.data.path == before
    with pytest.raises(RuntimeError):
        with open_wordnet(wordnet_dir):
            raise RuntimeError("boom")
    assert nltk.data.path == before


def test_missing_database_says_how_to_install_it(tmp_path):
    with pytest.raises(WordNetMissing, match=r"no WordNet database directory at .*apt-get install wordnet-base"):
        with open_wordnet(tmp_path / "absent"):
            pass
    root = write_database(tmp_path / "dict")
    (root / "data.noun").unlink()
    with pytest.raises(WordNetMissing, match=r"lacks data\.noun\. .*--wordnet-dir"):
        with open_wordnet(root):
            pass


def test_other_wordnet_versions_are_refused(tmp_path):
    root = write_database(tmp_path / "dict", version="2.1")
    with pytest.raises(ValueError, match=r"holds WordNet '2.1', not WordNet 3.0"):
        with open_wordnet(root):
            pass


def test_hierarchy_validation():
    with pytest.raises(ValueError, match="own hypernym"):
        Hierarchy("h", ("a", "b"), np.array([[0, 0]]))
    with pytest.raises(ValueError, match="sorted and unique"):
        Hierarchy("h", ("a", "b", "c"), np.array([[1, 0], [0, 1]]))
    with pytest.raises(ValueError, match=r"edge ids must lie in \[0, 2\)"):
        Hierarchy("h", ("a", "b"), np.array([[0, 2]]))
    with pytest.raises(ValueError, match="'zebra.n.01' is not a node"):
        subtree(Hierarchy.from_pairs("h", [("a", "b")]), "zebra.n.01", "z")


@pytest.mark.skipif(not MAN_LEXNAMES.exists(), reason="the lexnames(5WN) manual page is not installed")
def test_lexnames_match_the_manual_page():
    text = gzip.open(MAN_LEXNAMES, "rt").read()
    rows = re.findall(r"^(\d\d)\t(\S+)\s*\t", text, flags=re.M)
    assert [int(i) for i, _ in rows] == list(range(len(LEXNAMES)))
    assert tuple(name for _, name in rows) == LEXNAMES


@pytest.mark.skipif(not REAL.exists(), reason="Debian's wordnet-base is not installed")
def test_real_wordnet_counts():
    assert all((DEFAULT_DIR / f).exists() for f in DATABASE_FILES)
    with open_wordnet() as wn:
        nouns = noun_closure(wn)
    assert (nouns.n, nouns.edges.shape[0]) == (82115, 743086)  # the paper's 82,115 nouns
    mammals = mammal_closure(nouns)
    assert (mammals.n, mammals.edges.shape[0]) == (1180, 6540)
    # The released filter's other patterns (wordnet/mammals_filter.txt, each a whitespace then a name) can only
    # match the hypernym of a "hypo hyper" pair; read as searches they would remove nothing more, since none of
    # those names is the hypernym of a mammal pair.
    released = ("living_thing.n.01 object.n.01 organism.n.01 animal.n.01 entity.n.01 physical_entity.n.01 "
                "whole.n.02 vertebrate.n.01 chordate.n.01 beast_of_burden.n.01 work_animal.n.01 female.n.01 "
                "fissipedia.n.01 pup.n.01 abstraction.n.06 group.n.01 cub.n.03 young.n.01 young_mammal.n.01 "
                "domestic_animal.n.01 racer.n.03 male.n.01").split()
    assert not set(released) & {mammals.names[b] for b in mammals.edges[:, 1]}
