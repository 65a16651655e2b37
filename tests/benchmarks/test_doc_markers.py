"""benchmarks/doc_markers.py (a report written between its markers in a docs file) and the scripts that use it."""

import pytest

from tests.benchmarks.scripts import load_benchmark


def test_the_report_replaces_only_what_stands_between_its_own_markers(tmp_path):
    doc_markers = load_benchmark("doc_markers")
    doc = tmp_path / "doc.md"
    doc.write_text("intro\n<!-- a:begin -->\nold a\n<!-- a:end -->\n<!-- b:begin -->\nold b\n<!-- b:end -->\ntail\n")
    doc_markers.write_between_markers(doc, "b", "| new |\n")
    assert doc.read_text() == "intro\n<!-- a:begin -->\nold a\n<!-- a:end -->\n<!-- b:begin -->\n| new |\n<!-- b:end -->\ntail\n"
    doc_markers.write_between_markers(doc, "b", "| newer |\n")  # writing again replaces, never appends
    assert doc.read_text().count("| new") == 1 and "| newer |" in doc.read_text()


@pytest.mark.parametrize("text", ["no markers\n", "<!-- b:end -->\n<!-- b:begin -->\n",
                                  "<!-- b:begin -->\n<!-- b:end -->\n<!-- b:begin -->\n<!-- b:end -->\n"])
def test_a_missing_misordered_or_repeated_pair_is_refused_naming_file_and_markers(tmp_path, text):
    doc_markers = load_benchmark("doc_markers")
    doc = tmp_path / "doc.md"
    doc.write_text(text)
    with pytest.raises(ValueError, match=r"doc\.md: needs exactly one <!-- b:begin --> \.\.\. <!-- b:end --> pair"):
        doc_markers.write_between_markers(doc, "b", "x\n")
    assert doc.read_text() == text


def test_mixed_precision_refuses_a_bad_row_count_with_one_error_line(capsys):
    module = load_benchmark("mixed_precision")
    with pytest.raises(SystemExit) as e:
        module.main(["--rows", "5"])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith("error: --rows must be a positive multiple of 8, got 5")
