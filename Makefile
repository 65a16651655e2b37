# The README's two commands live here: `make demo` (the main job) and `make test` (the suite); `make docs` builds
# the documentation site with the API reference generated from the docstrings (warnings are errors).
# Everything installs into .venv; torch is installed first and pinned, so nothing pulls a CUDA build.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
TORCH   := torch==2.13.0
STAMP   := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: install demo geometry lorentz-geometry test bench docs clean

$(STAMP): pyproject.toml examples/hypliloc/pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e '.[test]' -e examples/hypliloc
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m hypliloc.demo --out runs/demo --data data/sim

geometry: $(STAMP)
	$(BIN)/python -m benchmarks.geometry --out runs/geometry.md

lorentz-geometry: $(STAMP)
	$(BIN)/python -m benchmarks.lorentz_geometry --out runs/lorentz_geometry.md

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q tests

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(BIN)/pip install -q -e '.[docs]'
	touch $(DOCS_STAMP)

# --strict: a docstring griffe cannot parse (a malformed section, an argument the signature lacks) fails, and so
# does a formula latex2mathml cannot convert (docs/extensions/rst_docstrings.py); the site goes to build/site
docs: $(DOCS_STAMP)
	$(BIN)/mkdocs build --strict

bench: $(STAMP)
	$(BIN)/python -m pytest -q -m benchmark tests

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
