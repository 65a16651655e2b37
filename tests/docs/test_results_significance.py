"""docs/results.md's tests of significance against what they are computed from: the "Significance" table is what
examples/hypliloc/studies/ablation_significance.py prints from the page's own ablation tables (while those tables
hold no recorded number there is no such table); the 2026-12-12 tests, which went to docs/changelog.md with the
unrecorded tables they were computed from, are still what the script prints from those tables, with their counts
of p-values; and "The hyperbolic branch" quotes the committed study (docs/runs/hyperbolic-branch: results.md's rows and Welch tests,
summary.json's per-seed values)."""

import json
import re
from pathlib import Path

from tests.hypliloc.studies.scripts import load_study

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "results.md"
STUDY = ROOT / "docs" / "runs" / "hyperbolic-branch"
CHANGELOG = ROOT / "docs" / "changelog.md"
HISTORY = "### The ablation study of 2026-12-12 (runs not recorded)"

significance = load_study("ablation_significance")  # its welch is benchmarks.significance's


def prose() -> str:
    return " ".join(DOC.read_text().split())


def section(title: str) -> str:
    text = DOC.read_text()
    start = text.index(f"\n## {title}")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def test_the_significance_table_is_what_the_script_prints(capsys):
    """With recorded rows the page's table is the script's output; without any (docs/runs/ablation holds no
    record yet, so every cell of the ablation tables reads "not recorded") the page has no table and says why."""
    rows = significance.read_rows(DOC)
    significance.main(["--doc", str(DOC)])
    out = capsys.readouterr().out.splitlines()
    printed = [ln for ln in out if ln.startswith("|")]
    text = section("Significance")
    table = [ln for ln in text.splitlines() if ln.startswith("|")]
    if rows:
        assert table == printed
        summary = [ln for ln in out if ln.startswith("Larger than the noise")]
        assert len(summary) == 1 and summary[0] in text
    else:
        assert table == [], "a Significance table with no recorded row of the ablation tables to compute it from"
        assert len(printed) == 2 + len(significance.PAIRS)
        assert all("fewer than 2 recorded seeds" in ln for ln in printed[2:])  # nothing to test either
        assert "The tables hold no recorded number yet, so there is nothing to test here" in " ".join(text.split())
        assert not re.search(r"\bp [=<] \d", text)


def history(tmp_path) -> Path:
    """The changelog's subsection of the 2026-12-12 study, alone in a file (the script reads a whole page)."""
    text = CHANGELOG.read_text()
    start = text.index(f"\n{HISTORY}\n")
    end = text.find("\n### ", start + 1)
    path = tmp_path / "ablation-2026-12-12.md"
    path.write_text(text[start:end if end >= 0 else None])
    return path


def test_the_2026_12_12_significance_table_is_what_the_script_prints_from_its_tables(tmp_path, capsys):
    page = history(tmp_path)
    significance.main(["--doc", str(page)])
    # the table of that time had the first five columns of today's (no paper direction, no verdict)
    printed = ["|".join(ln.split("|")[:6]) + "|" for ln in capsys.readouterr().out.splitlines() if ln.startswith("|")]
    text = page.read_text().split("\n#### Significance\n", 1)[1].split("\n#### ", 1)[0]
    assert [ln for ln in text.splitlines() if ln.startswith("|")] == printed
    assert not any(" | not in " in ln for ln in printed)


def test_the_2026_12_12_counts_of_p_values_are_its_tables(tmp_path):
    page = history(tmp_path)
    rows = significance.read_rows(page)
    ps = {label: significance.welch(rows[a], rows[b])[2] for a, b, label in significance.PAIRS}
    below = sorted(label for label, p in ps.items() if p < 0.05)
    assert below == ["Sph. -> Sph. + BEV", "base -> + fusion block", "base -> + graph attention"]
    assert [label for label, p in ps.items() if p < 0.05 / len(ps)] == ["Sph. -> Sph. + BEV"]
    doc = " ".join(page.read_text().split())
    assert "Three of the twelve p-values are below 0.05" in doc and len(ps) == 12
    for label in below:
        assert f"{label} ({ps[label]:.3f})" in doc, label
    assert "only Sph. -> Sph. + BEV is below 0.05 / 12" in doc


def study_rows() -> dict[str, dict[str, str]]:
    """``{variant: {column: cell}}`` of the study report's first table."""
    lines = [ln for ln in (STUDY / "results.md").read_text().splitlines() if ln.startswith("| `")]
    head = "| variant | seeds | t mean (m) | t median (m) | r mean (deg) | r median (deg) | t mean per seed |"
    cols = [c.strip() for c in head.strip("|").split("|")]
    return {ln.split("`")[1]: dict(zip(cols, [c.strip() for c in ln.strip("|").split("|")])) for ln in lines}


def study_tests() -> dict[tuple[str, str], tuple[str, str, str]]:
    """``{(variant, statistic): (t, df, p)}`` of the study report's Welch table."""
    out = {}
    for m in re.finditer(r"^\| paper -> (\S+) \| (\w+) \| [^|]+\| [^|]+\| (\S+) \| (\S+) \| (\S+) \|$",
                         (STUDY / "results.md").read_text(), re.M):
        out[m[1], m[2]] = (m[3], m[4], m[5])
    return out


def test_the_hyperbolic_branch_tables_are_the_studys():
    rows, tests = study_rows(), study_tests()
    assert len(tests) == 6
    text = section("The hyperbolic branch: what exp_0 does to the nodes it receives")
    for variant, row in rows.items():
        line = next(ln for ln in text.splitlines() if ln.startswith(f"| `{variant}` |"))
        assert f"| {row['t mean (m)']} | {row['t median (m)']} | {row['r mean (deg)']} | {row['r median (deg)']} | " \
               f"{row['t mean per seed']} |" in line, variant
        if variant != "paper":
            (t1, d1, p1), (t2, d2, p2) = tests[variant, "t_mean"], tests[variant, "r_mean"]
            assert f"| paper -> {variant} | {t1}, {d1}, {p1} | {t2}, {d2}, {p2} |" in text, variant


def test_the_geodesic_and_removal_claims_are_the_studys():
    rows, tests, doc = study_rows(), study_tests(), prose()
    summary = json.loads((STUDY / "summary.json").read_text())
    # one test of six below 0.05: geodesic's rotation
    below = [key for key, (_, _, p) in tests.items() if float(p) < 0.05]
    assert below == [("geodesic", "r_mean")] and not float(tests["geodesic", "r_mean"][2]) < 0.05 / 6
    assert f"p = {tests['geodesic', 'r_mean'][2]})" in doc and "one test of six" in doc
    r_seeds = {v: [summary[v]["seeds"][s]["mean"]["r_mean"] for s in sorted(summary[v]["seeds"])]
               for v in ("geodesic", "paper")}
    assert min(r_seeds["geodesic"]) > max(r_seeds["paper"])  # worse in every seed
    quoted = ", ".join(f"{x:.2f}" for x in r_seeds["geodesic"]) + " against " + \
        ", ".join(f"{x:.2f}" for x in r_seeds["paper"]) + " deg"
    assert quoted in doc
    assert f"{rows['geodesic']['r mean (deg)']} against {rows['paper']['r mean (deg)']} deg, p = " \
           f"{tests['geodesic', 'r_mean'][2]}" in doc
    assert f"({rows['geodesic']['t mean (m)']} against {rows['paper']['t mean (m)']} m, p = " \
           f"{tests['geodesic', 't_mean'][2]}:" in doc
    # removal: not larger than the seed spread, measured in the published layout only
    assert f"({rows['none']['t mean (m)']} against {rows['paper']['t mean (m)']} m, median " in doc
    assert f"(p = {tests['none', 't_mean'][2]} on the t mean, {tests['none', 'r_mean'][2]} on the r mean)" in doc
    assert f"(p = {tests['none', 't_mean'][2]} / {tests['none', 'r_mean'][2]})" in doc
    assert "In the published layout no form of the hyperbolic branch helps" in doc
    assert f"({rows['raw_learnable_c']['t mean (m)']} against {rows['paper']['t mean (m)']} m, p = " \
           f"{tests['raw_learnable_c', 't_mean'][2]}; r mean p = {tests['raw_learnable_c', 'r_mean'][2]})" in doc


def test_write_puts_the_table_between_the_markers_or_the_sentence_when_no_row_has_a_number(tmp_path, capsys):
    """``--write`` on the 2026-12-12 tables (rows with numbers) fills the marker block with the printed table; on a
    page whose tables hold no number it writes the sentence instead; a page without the markers is refused."""
    page = history(tmp_path)
    page.write_text(page.read_text() + "\n<!-- significance:begin -->\nold\n<!-- significance:end -->\n")
    significance.main(["--doc", str(page), "--write"])
    printed = capsys.readouterr().out.splitlines()
    block = page.read_text().split("<!-- significance:begin -->\n")[1].split("<!-- significance:end -->")[0]
    assert block.splitlines() == printed and "old" not in block
    empty = tmp_path / "empty.md"
    empty.write_text("# nothing\n<!-- significance:begin -->\nold\n<!-- significance:end -->\n")
    significance.main(["--doc", str(empty), "--write"])
    assert significance.NO_ROWS + "\n<!-- significance:end -->" in empty.read_text()
    bare = tmp_path / "bare.md"
    bare.write_text("# no markers\n")
    try:
        significance.main(["--doc", str(bare), "--write"])
    except SystemExit as e:
        assert e.code == 2 and "significance:begin" in capsys.readouterr().err
    else:
        raise AssertionError("a page without the markers was written")
    assert bare.read_text() == "# no markers\n"


def test_the_reading_of_the_study_is_its_summary():
    """The paragraph under the Significance table names the comparisons that pass: the summary line must list the
    same ones (each alone, then after Holm's correction), with every row at its full count of seeds."""
    rows = significance.read_rows(DOC)
    assert all(n == 3 for _, _, n in rows.values()), "the reading is of the whole study, three seeds a row"
    doc = prose()
    assert "of the comparisons above only those two pass, and only the fusion block's survives Holm's correction" \
        in doc
    assert ("(Welch, two-sided, each alone): base -> + spherical branch; base -> + fusion block. After Holm's "
            "correction over the 12 tested comparisons: base -> + fusion block.") in doc
