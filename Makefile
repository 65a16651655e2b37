# The README's two commands live here: `make demo` (the main job) and `make test` (the suite).
# Everything installs into .venv; torch is installed first and pinned, so nothing pulls a CUDA build.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
TORCH   := torch==2.13.0
STAMP   := $(VENV)/.installed

.PHONY: install demo geometry test bench clean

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
	$(BIN)/python benchmarks/geometry.py --out runs/geometry.md

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q tests

bench: $(STAMP)
	$(BIN)/python -m pytest -q -m benchmark tests

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
