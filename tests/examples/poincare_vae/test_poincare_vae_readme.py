"""examples/poincare_vae/README.md against the committed record it quotes (results/results.json, results.md): the
table between its markers, and the comparison of the two latents (gaps, mean +- std, Welch's p, the per-seed order)."""

import importlib.util
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
EXAMPLE = ROOT / "examples" / "poincare_vae"
RECORD = EXAMPLE / "results" / "results.json"

_spec = importlib.util.spec_from_file_location("significance_for_vae", ROOT / "benchmarks" / "significance.py")
significance = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(significance)


def readme() -> str:
    return " ".join((EXAMPLE / "README.md").read_text().split())


def test_the_readme_table_is_the_committed_table():
    text = (EXAMPLE / "README.md").read_text()
    block = re.search(r"<!-- results:begin[^>]*-->\n(.*?)<!-- results:end -->", text, re.S).group(1)
    record = (EXAMPLE / "results" / "results.md").read_text()
    assert block.strip().splitlines() == [ln for ln in record.split("Per seed:")[0].splitlines() if ln.startswith("|")]


def test_the_comparison_of_the_latents_is_the_record_and_welch_on_its_seeds(capsys):
    doc, summary = readme(), json.loads(RECORD.read_text())["summary"]
    tests = {metric: rest for metric, *rest in significance.run_tests(RECORD, "latent", ["elbo", "log_likelihood"])}
    for metric, name in (("elbo", "ELBO"), ("log_likelihood", "IWAE estimate")):
        first, other, ball, gauss, t, nu, p = tests[metric]
        assert (first, other) == ("poincare", "euclidean")
        assert (ball[0], ball[1]) == (summary["poincare"][f"{metric}_mean"], summary["poincare"][f"{metric}_std"])
        pair = f"({gauss[0]:.2f} +- {gauss[1]:.2f} against {ball[0]:.2f} +- {ball[1]:.2f})"
        assert f"by {gauss[0] - ball[0]:.2f} nats in" in doc and pair in doc, metric
        assert p < 0.05 and f"p = {p:.3f} for the {name}" in doc, metric
    significance.main(["--runs", str(RECORD), "--by", "latent", "--metric", "elbo", "log_likelihood"])
    printed = capsys.readouterr().out
    assert "--by latent --metric elbo log_likelihood" in doc
    assert all(f"| {p:.3f} |" in printed for *_, p in tests.values())


def test_every_gaussian_seed_scores_above_every_ball_seed():
    runs = json.loads(RECORD.read_text())["runs"]
    for metric in ("elbo", "log_likelihood"):
        ball = [r[metric] for r in runs if r["latent"] == "poincare"]
        gauss = [r[metric] for r in runs if r["latent"] == "euclidean"]
        assert len(ball) == len(gauss) == 3 and max(ball) < min(gauss), metric
    assert "every Gaussian seed scores above every ball seed on both" in readme()
