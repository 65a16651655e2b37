"""examples/tree_embedding/README.md against the committed results.md it quotes: the comparison of hypgeo with
geoopt and Euclidean on the ancestors, and the taxonomy d = 10 tie (one seed, geoopt at its cap in every row)."""

from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "tree_embedding"


def rows() -> dict[tuple[str, int, str], dict[str, str]]:
    """``{(tree, dim, geometry): {column: cell}}`` of results.md's table."""
    lines = [ln for ln in (EXAMPLE / "results.md").read_text().splitlines() if ln.startswith("| ")]
    cols = [c.strip() for c in lines[0].strip("|").split("|")]
    out = {}
    for ln in lines[1:]:
        cell = dict(zip(cols, [c.strip() for c in ln.strip("|").split("|")]))
        out[cell["tree"].split()[0], int(cell["dim"]), cell["geometry"]] = cell
    return out


def readme() -> str:
    return " ".join((EXAMPLE / "README.md").read_text().split())


def test_the_ancestor_comparison_is_the_table():
    r, doc = rows(), readme()
    anc = {k: float(v["MAP (hypernyms)"]) for k, v in r.items()}
    assert f"({anc['balanced', 2, 'hypgeo']:.3f} against {anc['balanced', 2, 'euclidean']:.3f} on the balanced tree " \
           f"in 2-d, {anc['balanced', 10, 'hypgeo']:.3f} against {anc['balanced', 10, 'euclidean']:.3f} in 10-d)" in doc
    assert all(anc[t, d, "hypgeo"] > anc[t, d, "euclidean"] for t in ("balanced", "random") for d in (2, 10))
    gap = {(t, d): anc[t, d, "hypgeo"] - anc[t, d, "geoopt"] for t in ("balanced", "random") for d in (2, 10)}
    assert f"ahead of geoopt by {gap['balanced', 2]:.2f} and {gap['balanced', 10]:.2f} on the balanced tree and by " \
           f"{gap['random', 2]:.2f} on the taxonomy in 2-d" in doc


def test_the_taxonomy_tie_is_the_table_and_the_table_does_not_explain_it():
    r, doc = rows(), readme()
    hyp, geo = r["random", 10, "hypgeo"], r["random", 10, "geoopt"]
    gap = float(hyp["MAP (hypernyms)"]) - float(geo["MAP (hypernyms)"])
    pair = f"({hyp['MAP (hypernyms)']} / {geo['MAP (hypernyms)']})"
    assert f"two balls are {gap:.3f} apart on the ancestors {pair}" in doc
    assert float(geo["MAP (closure)"]) > float(hyp["MAP (closure)"])
    assert f"ahead on the closure ({geo['MAP (closure)']} / {hyp['MAP (closure)']})" in doc
    # one seed per cell
    assert "seed 0," in (EXAMPLE / "results.md").read_text() and "Every cell is one training (seed 0)" in doc
    # geoopt at its cap in every row, the tied one included
    assert {r[t, d, "geoopt"]["max radius"] for t in ("balanced", "random") for d in (2, 10)} == {"6.21"}
    bal = r["balanced", 10, "hypgeo"]
    assert float(hyp["max radius"]) > float(bal["max radius"])
    assert f"hypgeo's largest radius here ({hyp['max radius']}) is above its {bal['max radius']} on the balanced " \
           "tree in 10-d, where it leads geoopt by 0.29" in doc
