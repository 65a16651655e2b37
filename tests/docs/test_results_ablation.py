"""docs/results.md's ablation tables against the study's committed records: every line and cell between the
``ablation-{table3,table4,table5,outlier}`` markers is what ``examples/hypliloc/studies/ablation.py`` writes from
docs/runs/ablation ("not recorded" where a run has no record), the page's account of the records and of the
study's setup is the script's, and no measured number of the ablation study stands outside the markers (the
unrecorded study of 2026-12-12 is in docs/changelog.md)."""

import re
from pathlib import Path

import pytest

from tests.hypliloc.studies.scripts import load_study

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "results.md"
RECORD = ROOT / "docs" / "runs" / "ablation"
NO_RECORD_YET = 'No run of the study has a record yet, so every cell reads "not recorded".'


@pytest.fixture(scope="module")
def ablation():
    return load_study("ablation")


def prose(text: str) -> str:
    return " ".join(text.split())


def ablation_part(ablation) -> str:
    """The page from its top to the hyperbolic branch's section (the ablation study's sections), the marked
    blocks left out (the tables' and the significance test's, both generated from the records)."""
    text = DOC.read_text().split("\n## The hyperbolic branch", 1)[0]
    for name in [ablation.marker_name(block) for block in ablation.DOC_BLOCKS] + ["significance"]:
        text = re.sub(rf"<!-- {name}:begin -->.*?<!-- {name}:end -->", "", text, flags=re.S)
    return text


def test_the_ablation_tables_are_the_records(ablation):
    assert ablation.docs_mismatches(DOC, RECORD, root=ROOT) == []


def test_the_page_says_whether_the_study_has_records(ablation):
    recorded = sorted(RECORD.glob("*/seed*/metrics.json"))
    doc = prose(DOC.read_text())
    if recorded:
        assert NO_RECORD_YET not in doc, f"{len(recorded)} runs are recorded under {RECORD.relative_to(ROOT)}"
    else:
        assert NO_RECORD_YET in doc
    assert "python -m examples.hypliloc.studies.ablation --record docs/runs/ablation --docs docs/results.md" in doc
    assert '(2026-12-12, "The ablation study of 2026-12-12")' in doc
    changelog = (ROOT / "docs" / "changelog.md").read_text()
    assert "\n### The ablation study of 2026-12-12 (runs not recorded)\n" in changelog
    assert changelog.index("\n## 2026-12-12\n") < changelog.index("\n### The ablation study of 2026-12-12")


def test_the_setup_is_the_scripts(ablation):
    setup = prose(DOC.read_text().split("\n## Setup\n", 1)[1].split("\n## ", 1)[0])
    train, runs = ablation.STUDY_TRAINING, ablation.STUDY_CITY["runs"]
    assert f"{runs[0]} training runs, {runs[1]} validation run and {runs[2]} test runs" in setup
    assert ablation.STUDY_CITY["scan_interval_s"] == 1.0 and "a scan a second" in setup
    seeds = ", ".join(str(s) for s in range(ablation.DEFAULT_SEEDS))
    assert f"{ablation.DEFAULT_EPOCHS} epochs and {ablation.DEFAULT_SEEDS} seeds ({seeds})" in setup
    assert train["amp"] == "none" and train["processes"] == 1
    assert f"float32, batch {train['batch_size']} in one process" in setup
    assert ablation.STUDY_PREPROCESS["rotation_frame"] == "world" and "rotation targets in the world frame" in setup
    assert ablation.STUDY_MODEL["sampling"] == "fps"
    first, second = ablation.STUDY_MODEL["sa_neighbours"]
    assert f"FPS centroids with {first} / {second} neighbours" in setup
    networks = {ablation.canonical_variant(r.variant) for rows in ablation.TABLES.values() for r in rows}
    total = len(networks) * ablation.DEFAULT_SEEDS
    assert f"{len(networks)} distinct networks x {ablation.DEFAULT_SEEDS} seeds = {total} trainings" in setup


def test_no_measured_number_of_the_study_outside_the_markers(ablation):
    """Errors, spreads, p-values, times and shares belong to the records' blocks; the 2026-12-12 figures to the
    changelog."""
    text = ablation_part(ablation)
    measured = re.findall(r"\d+(?:\.\d+)? ± \d|\bp [=<] \d|\d+(?:\.\d+)? ?(?:m|deg|s|ms|min|h|hours|%|FPS)\b", text)
    assert measured == []
    assert "runs/ablation-v3" not in text and "Status:" not in text
    speed = DOC.read_text().split("\n## Inference speed and memory", 1)[1].split("\n## ", 1)[0]
    # only the paper's own figures (its Table 6); the measured ones are the records' under docs/runs/bench
    assert re.findall(r"\d+(?:\.\d+)? ?(?:ms|FPS|MB|GB)\b", speed) == ["48 FPS", "6 GB"]
    assert "## Logs behind these numbers" not in DOC.read_text()
