"""docs/reference.md, the API reference mkdocstrings generates (`make docs`), covers every public module of hypgeo,
and mkdocs.yml puts it in the site's navigation."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _public_modules() -> list[str]:
    names = []
    for path in sorted((ROOT / "hypgeo").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__" or any(p.startswith("_") for p in parts):
            continue
        names.append(".".join(parts))
    return names


def test_every_public_module_has_a_reference_entry():
    directives = {line[4:].strip() for line in (ROOT / "docs" / "reference.md").read_text().splitlines()
                  if line.startswith("::: ")}
    # hypgeo.manifold and hypgeo.lorentz_manifold hold one class each, documented where users import it from
    one_class = {"hypgeo.manifold": "hypgeo.PoincareBall", "hypgeo.lorentz_manifold": "hypgeo.Lorentz"}
    wanted = {one_class.get(m, m) for m in _public_modules()}
    assert len(wanted) >= 10
    assert wanted == directives, (sorted(wanted - directives), sorted(directives - wanted))


def test_the_reference_is_in_the_site_navigation_and_built_statically():
    config = (ROOT / "mkdocs.yml").read_text()
    assert "reference.md" in config and "allow_inspection: false" in config
