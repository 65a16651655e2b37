"""The verdicts of examples/hypliloc/studies/ablation_significance.py: Holm's step-down procedure and the table's
"larger than the noise?" column, on made-up rows (the page's own table is tests/docs/test_results_significance.py's)."""

from hypothesis import given
from hypothesis import strategies as st

from tests.hypliloc.studies.scripts import load_study

significance = load_study("ablation_significance")

pvalues = st.dictionaries(st.text("abcdef", min_size=1, max_size=3), st.floats(0.0, 1.0), max_size=12)


@given(pvalues)
def test_holm_rejects_a_prefix_of_the_sorted_p_values_within_those_below_alpha(ps):
    rejected = significance.holm(ps)
    assert rejected <= {k for k, p in ps.items() if p < significance.ALPHA}
    if rejected:  # every p smaller than a rejected one is rejected too
        worst = max(ps[k] for k in rejected)
        assert {k for k, p in ps.items() if p < worst} <= rejected
    # Bonferroni's rejections are Holm's too
    assert {k for k, p in ps.items() if p < significance.ALPHA / len(ps)} <= rejected


def test_holm_steps_down():
    # 0.01 < 0.05 / 3, 0.02 < 0.05 / 2, 0.04 < 0.05 / 1: all three; with 0.03 second, 0.03 >= 0.025 stops there
    assert significance.holm({"a": 0.01, "b": 0.02, "c": 0.04}) == {"a", "b", "c"}
    assert significance.holm({"a": 0.01, "b": 0.03, "c": 0.04}) == {"a"}
    assert significance.holm({"a": 0.02, "b": 0.03}) == {"a", "b"}  # 0.02 < 0.05 / 2, then 0.03 < 0.05
    assert significance.holm({"a": 0.03, "b": 0.04}) == set()  # 0.03 >= 0.05 / 2


def _rows(**means):
    """Rows of three seeds with std 1 at the given means."""
    return {variant: (mean, 1.0, 3) for variant, mean in means.items()}


def test_the_verdict_says_the_direction_against_the_paper():
    first, second, label = significance.PAIRS[0]
    rows = _rows(**{first: 100.0, second: 50.0})
    down = significance.doc_table(rows, "x", {first: 9.0, second: 7.0})
    up = significance.doc_table(rows, "x", {first: 7.0, second: 9.0})
    noise = significance.doc_table(_rows(**{first: 100.0, second: 100.5}), "x", {first: 9.0, second: 7.0})
    assert down[2].startswith(f"| {label} |") and down[2].endswith("| 9.00 -> 7.00 | yes, as in the paper |")
    assert up[2].endswith("| 7.00 -> 9.00 | yes, the other way from the paper |")
    assert noise[2].endswith("| no |")
    assert f"(Welch, two-sided, each alone): {label}. After Holm's correction over the 1 tested comparisons: " \
           f"{label}." in down[-1]
    assert noise[-1].endswith("each alone): none. After Holm's correction over the 1 tested comparisons: none.")
