"""The cache directory names the source (hypliloc.data.preprocess.source_identity): two cities preprocessed into
one ``--cache`` folder get two caches; a copy of a city under another root gets the same one; a cache made from
other inputs is refused naming only the fields that differ (issue 31, item 6)."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import pytest

from hypliloc.data import preprocess as pp
from hypliloc.sim.simulator import SimConfig, simulate


@pytest.fixture(scope="module")
def cities(tmp_path_factory):
    """Two tiny simulated cities of the same layout (runs, scan counts, timestamps), from different seeds."""
    base = tmp_path_factory.mktemp("cities")
    tiny = SimConfig.tiny()
    for name, seed in (("a", tiny.seed), ("b", tiny.seed + 1)):
        simulate(base / name, config=dataclasses.replace(tiny, seed=seed), workers=1, progress=False)
    return base / "a", base / "b"


def _cache(root, cache_dir, **kw):
    return pp.preprocess("sim", root, cache_dir=cache_dir, config=pp.PRESETS["tiny"], workers=1, progress=False, **kw)


def test_two_cities_in_one_cache_folder_get_two_caches(cities, tmp_path):
    a, b = cities
    cache_a, cache_b = _cache(a, tmp_path / "c"), _cache(b, tmp_path / "c")
    assert cache_a != cache_b and cache_a.parent == cache_b.parent == tmp_path / "c"
    key = pp.PRESETS["tiny"].key()
    assert cache_a.name.startswith(f"sim-{key}-") and cache_b.name.startswith(f"sim-{key}-")
    made_a, made_b = (json.loads((c / "config.json").read_text()) for c in (cache_a, cache_b))
    assert made_a["source"]["key"] == cache_a.name.rsplit("-", 1)[1]
    assert made_a["source"]["key"] != made_b["source"]["key"]
    assert set(made_a["source"]["runs"]) == set(made_b["source"]["runs"])
    assert made_a["root"] == str(a.resolve()) and made_b["root"] == str(b.resolve())
    # each cache holds its own city's targets
    assert json.loads((cache_a / "stats.json").read_text()) != json.loads((cache_b / "stats.json").read_text())


def test_a_copy_of_the_city_keeps_its_cache_and_a_subset_of_splits_the_same_folder(cities, tmp_path, capsys):
    a, _ = cities
    cache = _cache(a, tmp_path / "c", splits=("test",))
    copy = tmp_path / "copy"
    shutil.copytree(a, copy, ignore=shutil.ignore_patterns("hypliloc_cache"))
    again = _cache(copy, tmp_path / "c")
    assert again == cache  # the same data under another root, all splits: the same cache, its scans reused
    first, second = re.findall(r"\((\d+) processed now, (\d+) already cached\)", capsys.readouterr().out)
    assert first[1] == "0" and int(second[0]) > 0 and int(second[1]) == int(first[0])  # only the val scans are new
    assert json.loads((cache / "config.json").read_text())["root"] == str(a.resolve())  # where it was made from


def test_a_cache_made_from_other_inputs_names_only_the_fields_that_differ(cities, tmp_path):
    a, _ = cities
    cache = _cache(a, tmp_path / "c")
    made = json.loads((cache / "config.json").read_text())
    run = sorted(made["source"]["runs"])[0]
    scans = made["source"]["runs"][run]["scans"]
    made["source"]["runs"][run]["scans"] = scans + 5
    made["config"]["seed"] = 7
    made["root"] = "/elsewhere"  # not compared: where it was first made from
    (cache / "config.json").write_text(json.dumps(made))
    with pytest.raises(ValueError) as err:
        _cache(a, tmp_path / "c")
    message = str(err.value)
    assert message == (f"{cache / 'config.json'}: this cache was made from other inputs (config.seed 7 in the cache, "
                       f"0 now; source.runs.{run}.scans {scans + 5} in the cache, {scans} now); use another --cache "
                       "directory")


def test_source_identity_follows_the_data_not_the_directory(cities):
    from hypliloc.data.registry import SPLITS, get_dataset

    spec = get_dataset("sim")
    a, b = cities

    def identity(root):
        indexes, unreadable, _, _ = pp._index_runs(spec, root, spec.splits(root), list(SPLITS), skip_bad=False)
        return indexes, pp.source_identity(indexes, unreadable)

    indexes, source = identity(a)
    assert source == identity(a)[1] and source["key"] != identity(b)[1]["key"]
    run = sorted(indexes)[0]
    assert source["runs"][run] == {"scans": len(indexes[run].timestamps), "first": int(indexes[run].timestamps[0]),
                                   "last": int(indexes[run].timestamps[-1])}
    # one scan file of another size (another scan) is another source; a run that cannot be read is named
    grown = dict(indexes)
    path = indexes[run].paths[0]
    size = path.stat().st_size
    try:
        with open(path, "ab") as f:
            f.write(b"\0" * 16)
        assert pp.source_identity(grown, {})["key"] != source["key"]
    finally:
        with open(path, "r+b") as f:
            f.truncate(size)
    del grown[run]
    gone = pp.source_identity(grown, {run: "FileNotFoundError"})
    assert gone["runs"][run] == {"unreadable": "FileNotFoundError"} and gone["key"] != source["key"]
